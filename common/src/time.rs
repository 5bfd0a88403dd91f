//! Time on the tick grid, and durations as people write them.

/// t_k = k·T in seconds, computed from the integer k (never accumulated).
///
/// k·T in 64 bits (584 years of nanoseconds) converts to f64 in one instruction, where
/// the 128-bit product goes through a software routine; both conversions round the same
/// integer to nearest, so the result is the same bit for bit.
#[inline]
pub fn tick_time_s(k: u64, period_ns: u64) -> f64 {
    match k.checked_mul(period_ns) {
        Some(ns) => ns as f64 / 1e9,
        None => (u128::from(k) * u128::from(period_ns)) as f64 / 1e9,
    }
}

/// N = round(D/T): the number of integration steps of a run of `duration_s`.
pub fn tick_count(duration_s: f64, period_ns: u64) -> u64 {
    (duration_s * 1e9 / period_ns as f64).round() as u64
}

/// Why a duration could not be read.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum DurationError {
    #[error(
        "{text:?} is not a duration: write seconds (20, 0.5) or numbers with the units h, m, \
         s, ms (30s, 10m, 1h, 1m30s, 500ms)"
    )]
    Malformed { text: String },
    #[error(
        "{text:?}: a run lasts longer than zero; write a positive duration such as 20 or 1m30s"
    )]
    NotPositive { text: String },
}

/// Reads `20`, `0.5`, `30s`, `10m`, `1h`, `500ms` and sums like `1m30s` or `1h 2m` as
/// seconds.
pub fn parse_duration_s(text: &str) -> Result<f64, DurationError> {
    let malformed = || DurationError::Malformed {
        text: text.to_string(),
    };
    let trimmed = text.trim();
    if trimmed.starts_with('-') {
        return Err(DurationError::NotPositive {
            text: text.to_string(),
        });
    }
    if let Ok(seconds) = trimmed.parse::<f64>() {
        if !seconds.is_finite() {
            return Err(malformed());
        }
        if seconds <= 0.0 {
            return Err(DurationError::NotPositive {
                text: text.to_string(),
            });
        }
        return Ok(seconds);
    }
    let mut rest = trimmed;
    let mut total = 0.0;
    let mut parts = 0;
    while !rest.is_empty() {
        let number_len = rest
            .find(|c: char| !(c.is_ascii_digit() || c == '.'))
            .unwrap_or(rest.len());
        if number_len == 0 {
            return Err(malformed());
        }
        let value: f64 = rest[..number_len].parse().map_err(|_| malformed())?;
        rest = &rest[number_len..];
        let unit_len = rest
            .find(|c: char| !c.is_ascii_alphabetic())
            .unwrap_or(rest.len());
        let scale = match &rest[..unit_len] {
            "h" => 3600.0,
            "m" | "min" => 60.0,
            "s" => 1.0,
            "ms" => 1e-3,
            _ => return Err(malformed()),
        };
        rest = rest[unit_len..].trim_start();
        total += value * scale;
        parts += 1;
    }
    if parts == 0 || !total.is_finite() {
        return Err(malformed());
    }
    if total <= 0.0 {
        return Err(DurationError::NotPositive {
            text: text.to_string(),
        });
    }
    Ok(total)
}

/// True when tick `k` is a positive multiple of `every` (> 0): how "every n-th tick"
/// settings (injected faults) pick their ticks.
pub fn every(every: u64, k: u64) -> bool {
    every > 0 && k > 0 && k.is_multiple_of(every)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_time_is_exact_on_the_grid() {
        assert_eq!(tick_time_s(7600, 1_000_000), 7.6);
        assert_eq!(tick_time_s(20_000, 1_000_000), 20.0);
        assert_eq!(tick_count(20.0, 1_000_000), 20_000);
        assert_eq!(tick_count(0.5, 1_000_000), 500);
    }

    #[test]
    fn the_64_bit_product_converts_as_the_128_bit_one() {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        for _ in 0..100_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let k = state >> (state % 40);
            let period = (state % 10_000_000_000).max(1);
            let wide = (u128::from(k) * u128::from(period)) as f64 / 1e9;
            assert_eq!(
                tick_time_s(k, period).to_bits(),
                wide.to_bits(),
                "{k} · {period}"
            );
        }
        let wide = (u128::from(u64::MAX) * 3) as f64 / 1e9;
        assert_eq!(tick_time_s(u64::MAX, 3), wide);
    }

    #[test]
    fn durations_parse_with_units() {
        assert_eq!(parse_duration_s("20").unwrap(), 20.0);
        assert_eq!(parse_duration_s("0.5").unwrap(), 0.5);
        assert_eq!(parse_duration_s("30s").unwrap(), 30.0);
        assert_eq!(parse_duration_s("10m").unwrap(), 600.0);
        assert_eq!(parse_duration_s("1h").unwrap(), 3600.0);
        assert_eq!(parse_duration_s("1m30s").unwrap(), 90.0);
        assert_eq!(parse_duration_s("500ms").unwrap(), 0.5);
        assert_eq!(parse_duration_s("1h 2m").unwrap(), 3720.0);
        assert_eq!(parse_duration_s("1.5h").unwrap(), 5400.0);
        assert!(matches!(
            parse_duration_s("-5"),
            Err(DurationError::NotPositive { .. })
        ));
        assert!(matches!(
            parse_duration_s("0s"),
            Err(DurationError::NotPositive { .. })
        ));
        assert!(parse_duration_s("5 parsecs").is_err());
        assert!(parse_duration_s("m").is_err());
        assert!(parse_duration_s("inf").is_err());
        assert!(parse_duration_s("soon").is_err());
        assert!(parse_duration_s("").is_err());
    }
}
