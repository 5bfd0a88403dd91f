//! The wire messages as the bytes docs/wire.md lays out, and back: what crosses Zenoh is
//! exactly what lies in shared memory. The casts are zerocopy's: its derives on the wire
//! types (in `afsmc_common::wire`) prove at compile time that a message has no padding
//! and that any bytes of its length are one, so nothing here is `unsafe`.

use afsmc_common::wire::{
    ControlInput, ControllerStatus, ControllerTelemetry, PlantState, PlantStatus, PlantTelemetry,
};
use zerocopy::{FromBytes, Immutable, IntoBytes, KnownLayout};

mod sealed {
    pub trait Sealed {}
}

/// A wire message: `#[repr(C)]`, no padding and every bit pattern valid (both checked
/// by zerocopy's derives), every field an integer or a float.
pub trait Wire:
    sealed::Sealed
    + Copy
    + std::fmt::Debug
    + Send
    + iceoryx2::prelude::ZeroCopySend
    + FromBytes
    + IntoBytes
    + Immutable
    + KnownLayout
    + 'static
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
    value.as_bytes()
}

/// The message in `bytes`, or None when the length is not the message's.
pub fn from_bytes<T: Wire>(bytes: &[u8]) -> Option<T> {
    T::read_from_bytes(bytes).ok()
}
