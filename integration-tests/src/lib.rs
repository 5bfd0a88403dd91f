//! Helpers for the end-to-end tests: building and locating the real binaries.
