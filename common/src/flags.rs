//! The status bits carried by control and state messages and OR-ed into the `flags`
//! column of `telemetry.csv`. Controller bits are the low 16, plant bits the high 16.

/// Controller: this control is the safe value (no fresh state sample).
pub const SAFE_STATE: u32 = 1 << 0;
/// Controller: u was clipped to ±u-max.
pub const SATURATED: u32 = 1 << 1;
/// Controller: the projection acted (ĝ below g-min, a θg update refused, or a θ clipped).
pub const PROJECTION: u32 = 1 << 2;
/// Controller: the printed normalisation's sum underflowed (0/0 as printed).
pub const BASIS_UNDERFLOW: u32 = 1 << 3;
/// Controller: the law produced a u that is not finite.
pub const NON_FINITE_CONTROL: u32 = 1 << 4;
/// Controller: the state sample was rejected (not finite or out of its physical range).
pub const REJECTED_STATE: u32 = 1 << 5;
/// Controller: this control answers a warm-up state (u = 0; it answers no tick).
pub const WARMUP_ANSWER: u32 = 1 << 7;
/// Controller: u was held to the rate limit |Δu| ≤ u-rate-max-per-tick.
pub const RATE_LIMITED: u32 = 1 << 6;
/// Controller: an operator's change (or a scheduled one) took effect at this tick
/// (`afsmc set`, `stop`, `estop`, `resume`; docs/wire.md §10). Telemetry only.
pub const OPERATOR: u32 = 1 << 8;
/// Controller: held in the safe state by an operator's `afsmc estop` (u = safe-u, the
/// law not stepped) until `afsmc resume`. This control answers the tick.
pub const ESTOP: u32 = 1 << 9;
/// Controller: the cart is beyond `limits.cart-position-m`, the soft limit inside the
/// track: the angle's reference is set aside and the cart is brought back to the centre
/// with the pole held up (docs/control-problem.md, "The cart's soft limit").
pub const CART_LIMIT: u32 = 1 << 10;

/// Plant: no control arrived for this tick in time; the fallback was applied.
pub const DEADLINE_MISS: u32 = 1 << 16;
/// Plant: the control was not finite; refused, the fallback was applied.
pub const CONTROL_REFUSED: u32 = 1 << 17;
/// Plant: |x1| is beyond the fallen-pendulum limit.
pub const FALLEN: u32 = 1 << 18;
/// Plant: this tick was skipped after an overrun (no state published; fallback integrated).
pub const SKIPPED_TICK: u32 = 1 << 19;
/// Plant: a fault was injected at this tick on purpose (`[faults]` in the configuration).
pub const INJECTED_FAULT: u32 = 1 << 20;
/// Plant, on a state: a warm-up exchange before tick 0, not a tick (docs/wire.md §5.1).
pub const WARMUP: u32 = 1 << 23;

/// The sequence numbers of warm-up states: far above any tick's.
pub const WARMUP_SEQ_BASE: u64 = 1 << 62;
/// Plant: the u applied was clipped to the plant's own actuator limit (`plant.actuator-u-max`).
pub const ACTUATOR_LIMITED: u32 = 1 << 21;
/// Plant, also in PlantState: the rate x2 is not measured (`x2_rad_s` is NaN); only the
/// angle is. The controller estimates the rate from the angle (`controller.rate-estimate`).
pub const RATE_NOT_MEASURED: u32 = 1 << 22;
/// Plant, on a state only: this is the run's last tick (k = N, or the pendulum fell at it);
/// the plant's final status follows. A controller does not take the silence after it for
/// a lost plant (docs/wire.md §5.8). Never in telemetry.
pub const LAST_TICK: u32 = 1 << 24;
/// Plant, on a state only: the cart's position x3 is measured (`x3_m` holds it; NaN
/// otherwise). A plant that knows nothing of a cart leaves this and the next bit clear.
pub const CART_POSITION_MEASURED: u32 = 1 << 25;
/// Plant, on a state only: the cart's velocity x4 is measured (`x4_m_s` holds it).
pub const CART_VELOCITY_MEASURED: u32 = 1 << 26;
/// Plant: |x3| passed `plant.track-half-length-m`, the end of the track: the run ends at
/// this tick.
pub const TRACK_END: u32 = 1 << 27;
