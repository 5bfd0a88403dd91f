//! The wire contract: the messages the processes exchange, byte for byte, and the names
//! of the services they use. `docs/wire.md` documents every field's offset, size and unit.
//!
//! Every message is `#[repr(C)]`, has no padding, and carries a versioned type name: a
//! peer built with another layout is refused by iceoryx2 when it opens the service
//! (`IncompatibleTypes`), and the process says so, naming both versions. The zerocopy
//! derives prove at compile time that a message has no padding (`IntoBytes`) and that
//! every bit pattern is one (`FromBytes`): the bridge casts them to and from wire bytes
//! with no `unsafe`.

use iceoryx2::prelude::*;
use zerocopy::{FromBytes, Immutable, IntoBytes, KnownLayout};

/// The version of the wire layout; part of every type name.
pub const WIRE_VERSION: u32 = 3;

/// The plant's state at one tick. Published by the plant on `afsmc/<instance>/state`.
#[derive(
    Debug, Clone, Copy, PartialEq, ZeroCopySend, FromBytes, IntoBytes, Immutable, KnownLayout,
)]
#[repr(C)]
#[type_name("afsmc/PlantState/v3")]
pub struct PlantState {
    /// Changes whenever a plant process starts (any value; a new one means seq restarts).
    pub epoch: u64,
    /// The tick index k on the plant's grid.
    pub seq: u64,
    /// The plant's period T (ns).
    pub period_ns: u64,
    /// CLOCK_MONOTONIC at publish, on the plant's host (ns).
    pub publish_ns: u64,
    /// t_k = k·T (s).
    pub t_s: f64,
    /// The measured angle (rad) and rate (rad/s).
    pub x1_rad: f64,
    pub x2_rad_s: f64,
    /// The cart's measured position (m) and velocity (m/s): NaN unless the flags say
    /// CART_POSITION_MEASURED, CART_VELOCITY_MEASURED.
    pub x3_m: f64,
    pub x4_m_s: f64,
    /// Plant bits of [`crate::flags`].
    pub flags: u32,
    /// [`WIRE_VERSION`].
    pub wire_version: u32,
}

/// The control answering one state. Published by the controller on `afsmc/<instance>/control`.
#[derive(
    Debug, Clone, Copy, PartialEq, ZeroCopySend, FromBytes, IntoBytes, Immutable, KnownLayout,
)]
#[repr(C)]
#[type_name("afsmc/ControlInput/v3")]
pub struct ControlInput {
    /// The epoch and seq of the state this answers (for a safe-state control: the last seen).
    pub epoch: u64,
    pub seq: u64,
    /// The answered state's `publish_ns`, echoed, so the plant measures the round trip on its clock.
    pub state_publish_ns: u64,
    /// CLOCK_MONOTONIC at publish, on the controller's host (ns).
    pub publish_ns: u64,
    /// The control u (after saturation).
    pub u: f64,
    /// Controller bits of [`crate::flags`] (SAFE_STATE: this answers no tick).
    pub flags: u32,
    /// [`WIRE_VERSION`].
    pub wire_version: u32,
}

impl ControlInput {
    /// The answer to `state`: u and the controller's `flags`, stamped with the clock now
    /// (the state's epoch, seq and `publish_ns` echoed).
    #[inline]
    pub fn answering(state: &PlantState, u: f64, flags: u32) -> Self {
        Self {
            epoch: state.epoch,
            seq: state.seq,
            state_publish_ns: state.publish_ns,
            publish_ns: crate::iox::monotonic_ns(),
            u,
            flags,
            wire_version: WIRE_VERSION,
        }
    }
}

/// What the controller computed at one tick. On `afsmc/<instance>/telemetry/controller`.
#[derive(
    Debug, Clone, Copy, PartialEq, ZeroCopySend, FromBytes, IntoBytes, Immutable, KnownLayout,
)]
#[repr(C)]
#[type_name("afsmc/ControllerTelemetry/v3")]
pub struct ControllerTelemetry {
    pub epoch: u64,
    pub seq: u64,
    pub t_s: f64,
    /// The observed state the law used.
    pub x1_rad: f64,
    pub x2_rad_s: f64,
    pub xd_rad: f64,
    pub e_rad: f64,
    pub s: f64,
    pub u: f64,
    pub f_hat: f64,
    pub g_hat: f64,
    pub h_hat: f64,
    /// The cart as the controller saw it: x3 (m), x4 measured or estimated (m/s), and
    /// x3d, the cart's target (m); NaN where no cart was seen or no outer loop acts.
    pub x3_m: f64,
    pub x4_m_s: f64,
    pub x3d_m: f64,
    /// Time spent in the control law (ns).
    pub compute_ns: u64,
    /// State publish → controller wake (ns), both on this host's CLOCK_MONOTONIC.
    pub state_age_ns: u64,
    /// Controller bits of [`crate::flags`]; REJECTED_STATE: the columns above are not a control.
    pub flags: u32,
    pub wire_version: u32,
}

/// What only the plant knows at one tick. On `afsmc/<instance>/telemetry/plant`.
#[derive(
    Debug, Clone, Copy, PartialEq, ZeroCopySend, FromBytes, IntoBytes, Immutable, KnownLayout,
)]
#[repr(C)]
#[type_name("afsmc/PlantTelemetry/v3")]
pub struct PlantTelemetry {
    pub epoch: u64,
    pub seq: u64,
    pub t_s: f64,
    /// The true state (rad, rad/s).
    pub x1_rad: f64,
    pub x2_rad_s: f64,
    /// The cart's true position (m) and velocity (m/s); NaN from a plant that has no cart.
    pub x3_m: f64,
    pub x4_m_s: f64,
    /// The true f(x), g(x) and d(t).
    pub f: f64,
    pub g: f64,
    pub d: f64,
    /// The u integrated over this tick.
    pub u_applied: f64,
    /// The u the controller sent for this tick (NaN if none came).
    pub u_received: f64,
    /// State publish → control received (ns, on the plant's clock); 0 if none came.
    pub round_trip_ns: u64,
    /// Actual wake − scheduled deadline (ns); 0 in lockstep.
    pub lateness_ns: i64,
    /// Plant bits of [`crate::flags`].
    pub flags: u32,
    pub wire_version: u32,
}

/// The controller's counters, published at least once a second and at exit on
/// `afsmc/<instance>/status/controller` (the newest sample is what counts).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    FromBytes,
    IntoBytes,
    Immutable,
    KnownLayout,
)]
#[repr(C)]
#[type_name("afsmc/ControllerStatus/v3")]
pub struct ControllerStatus {
    /// The controller process (a restarted one has another pid).
    pub pid: u32,
    pub wire_version: u32,
    /// 1 once the process is stopping (this is its last status).
    pub final_status: u32,
    /// 1 while in the safe state.
    pub in_safe_state: u32,
    pub answered: u64,
    /// States rejected: not finite, outside the physical limits, other wire version.
    pub rejected: u64,
    /// Gaps in seq within an epoch.
    pub lost: u64,
    pub duplicates: u64,
    pub out_of_order: u64,
    /// Queued states passed over because a newer one was there.
    pub skipped_stale: u64,
    pub safe_state_entries: u64,
    pub safe_controls: u64,
    pub lost_telemetry: u64,
    pub epoch_changes: u64,
    /// 1 if θ was restored from a checkpoint at start.
    pub resumed_from_checkpoint: u64,
    /// The cost of recording, in the same run: time spent publishing telemetry rows
    /// (after the control is sent, so never on the round trip), summed and the largest
    /// of one tick, ns.
    pub telemetry_publish_ns_total: u64,
    pub telemetry_publish_ns_max: u64,
    /// States from a publisher other than the plant pinned at the handshake: counted,
    /// never answered or adapted on.
    pub foreign_samples: u64,
    /// States whose period differs from this controller's (also counted in `rejected`).
    pub wrong_period: u64,
    /// Warm-up states answered (docs/wire.md §5.1).
    pub warmup_answered: u64,
}

/// The plant's counters, published at least once a second and at exit on
/// `afsmc/<instance>/status/plant`.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    FromBytes,
    IntoBytes,
    Immutable,
    KnownLayout,
)]
#[repr(C)]
#[type_name("afsmc/PlantStatus/v3")]
pub struct PlantStatus {
    pub pid: u32,
    pub wire_version: u32,
    pub final_status: u32,
    /// Controls from a publisher other than the controller pinned at the handshake:
    /// counted, never applied.
    pub foreign_controls: u32,
    pub epoch: u64,
    /// Ticks run so far (the last seq + 1).
    pub ticks: u64,
    pub deadline_misses: u64,
    pub skipped_ticks: u64,
    /// Controls for a seq already answered, for a tick already settled, for another epoch.
    pub duplicate_controls: u64,
    pub late_controls: u64,
    pub other_epoch_controls: u64,
    pub safe_state_controls: u64,
    pub wrong_version_controls: u64,
    pub lost_telemetry: u64,
    /// Faults injected: states not published, states published with NaN.
    pub dropped_states: u64,
    pub corrupted_states: u64,
    /// The warm-up before tick 0 (docs/wire.md §5.1): exchanges sent, and answered in time.
    pub warmup_exchanges: u64,
    pub warmup_answered: u64,
}

/// The names of one instance's services.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ServiceNames {
    pub state: String,
    pub state_event: String,
    pub control: String,
    pub control_event: String,
    pub controller_telemetry: String,
    pub plant_telemetry: String,
    pub controller_status: String,
    pub plant_status: String,
}

impl ServiceNames {
    /// Every service of `instance`, under `afsmc/<instance>/`.
    pub fn new(instance: &str) -> Self {
        let base = format!("afsmc/{instance}");
        Self {
            state: format!("{base}/state"),
            state_event: format!("{base}/state/event"),
            control: format!("{base}/control"),
            control_event: format!("{base}/control/event"),
            controller_telemetry: format!("{base}/telemetry/controller"),
            plant_telemetry: format!("{base}/telemetry/plant"),
            controller_status: format!("{base}/status/controller"),
            plant_status: format!("{base}/status/plant"),
        }
    }
}

/// Why an instance name was refused.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("instance name {0:?}: use 1 to 48 characters from a-z, A-Z, 0-9, '-' and '_'")]
pub struct InstanceNameError(pub String);

/// Checks an instance name (it becomes part of service and file names).
pub fn check_instance_name(name: &str) -> Result<(), InstanceNameError> {
    let ok = !name.is_empty()
        && name.len() <= 48
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok {
        Ok(())
    } else {
        Err(InstanceNameError(name.into()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, size_of};

    /// The sizes docs/wire.md states; a change here is a new wire version.
    #[test]
    fn layouts_have_the_documented_sizes_and_no_padding() {
        assert_eq!(size_of::<PlantState>(), 80);
        assert_eq!(size_of::<ControlInput>(), 48);
        assert_eq!(size_of::<ControllerTelemetry>(), 144);
        assert_eq!(size_of::<PlantTelemetry>(), 120);
        assert_eq!(size_of::<ControllerStatus>(), 144);
        assert_eq!(size_of::<PlantStatus>(), 128);
        assert_eq!(align_of::<PlantState>(), 8);
        assert_eq!(std::mem::offset_of!(PlantState, x3_m), 56);
        assert_eq!(std::mem::offset_of!(PlantState, flags), 72);
        assert_eq!(std::mem::offset_of!(ControlInput, u), 32);
        assert_eq!(std::mem::offset_of!(ControllerTelemetry, x3_m), 96);
        assert_eq!(std::mem::offset_of!(ControllerTelemetry, compute_ns), 120);
        assert_eq!(std::mem::offset_of!(PlantTelemetry, x3_m), 40);
        assert_eq!(std::mem::offset_of!(PlantTelemetry, lateness_ns), 104);
    }

    /// The bytes a message crosses a bridge as are its fields at docs/wire.md's offsets,
    /// and they read back as the same message; bytes of another length are refused.
    #[test]
    fn messages_cast_to_their_wire_bytes_and_back() {
        let state = PlantState {
            epoch: 7,
            seq: 42,
            period_ns: 1_000_000,
            publish_ns: 9,
            t_s: 0.042,
            x1_rad: -0.5,
            x2_rad_s: 1.25,
            x3_m: 0.125,
            x4_m_s: f64::NAN,
            flags: 3,
            wire_version: WIRE_VERSION,
        };
        let bytes = state.as_bytes();
        assert_eq!(bytes.len(), 80);
        assert_eq!(bytes[8..16], 42u64.to_ne_bytes());
        assert_eq!(bytes[40..48], (-0.5f64).to_ne_bytes());
        assert_eq!(bytes[56..64], 0.125f64.to_ne_bytes());
        assert_eq!(bytes[72..76], 3u32.to_ne_bytes());
        let back = PlantState::read_from_bytes(bytes).expect("80 bytes");
        assert_eq!(back.as_bytes(), bytes);
        assert!(PlantState::read_from_bytes(&bytes[..79]).is_err());
        let status = PlantStatus {
            pid: 1,
            ticks: 5,
            ..PlantStatus::default()
        };
        assert_eq!(
            PlantStatus::read_from_bytes(status.as_bytes()).ok(),
            Some(status)
        );
    }

    #[test]
    fn instance_names_are_checked() {
        assert!(check_instance_name("run-1_a").is_ok());
        assert!(check_instance_name("").is_err());
        assert!(check_instance_name("a/b").is_err());
        assert_eq!(ServiceNames::new("x").control, "afsmc/x/control");
    }
}
