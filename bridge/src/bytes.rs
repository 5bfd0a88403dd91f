//! The wire messages as the bytes docs/wire.md lays out, and back: what crosses Zenoh is
//! exactly what lies in shared memory.

use afsmc_common::wire::{
    ControlInput, ControllerStatus, ControllerTelemetry, PlantState, PlantStatus, PlantTelemetry,
};

mod sealed {
    pub trait Sealed {}
}

/// A wire message: `#[repr(C)]`, no padding (pinned by `afsmc_common::wire`'s layout
/// test), every field an integer or a float.
pub trait Wire:
    sealed::Sealed + Copy + std::fmt::Debug + Send + iceoryx2::prelude::ZeroCopySend + 'static
{
}

macro_rules! wire {
    ($($t:ty),*) => {$(
        impl sealed::Sealed for $t {}
        impl Wire for $t {}
    )*};
}
wire!(
    PlantState,
    ControlInput,
    ControllerTelemetry,
    PlantTelemetry,
    ControllerStatus,
    PlantStatus
);

/// The message's bytes, as they lie in memory.
pub fn as_bytes<T: Wire>(value: &T) -> &[u8] {
    // SAFETY: `T` is one of the wire messages: `repr(C)` with no padding, so every one of
    // its `size_of::<T>()` bytes is initialised; the slice borrows `value`.
    unsafe { std::slice::from_raw_parts((value as *const T).cast::<u8>(), size_of::<T>()) }
}

/// The message in `bytes`, or None when the length is not the message's.
pub fn from_bytes<T: Wire>(bytes: &[u8]) -> Option<T> {
    if bytes.len() != size_of::<T>() {
        return None;
    }
    // SAFETY: exactly `size_of::<T>()` bytes are read (unaligned), and every bit pattern
    // is a valid wire message: its fields are plain integers and floats.
    Some(unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<T>()) })
}
