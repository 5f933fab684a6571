//! Refusals under a budget (429, 503, 507) are the server working as configured, not failing:
//! each code is logged at WARN at most once per interval, with how many were refused since the
//! last line, so a flood of refused requests cannot flood the log.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use proto::ErrorCode;

/// One line per code at most this often.
pub const INTERVAL: Duration = Duration::from_secs(10);

/// Per code: refusals not yet logged, and when the last line went out.
struct Counts {
    by_code: HashMap<ErrorCode, (u64, Option<Instant>)>,
}

static COUNTS: Mutex<Option<Counts>> = Mutex::new(None);

/// What [`note`] decides for one refusal: log a line with this many refusals, or stay quiet.
fn count(counts: &mut Counts, code: ErrorCode, now: Instant) -> Option<u64> {
    let (n, last) = counts.by_code.entry(code).or_insert((0, None));
    *n += 1;
    if last.is_none_or(|t| now.saturating_duration_since(t) >= INTERVAL) {
        *last = Some(now);
        return Some(std::mem::take(n));
    }
    None
}

/// Counts one refusal with `code`; logs at WARN when the interval for that code has passed.
pub fn note(code: ErrorCode, message: &str) {
    let mut guard = COUNTS.lock().unwrap_or_else(|e| e.into_inner());
    let counts = guard.get_or_insert_with(|| Counts {
        by_code: HashMap::new(),
    });
    if let Some(n) = count(counts, code, Instant::now()) {
        drop(guard);
        tracing::warn!(
            code = code.as_str(),
            refused = n,
            last = message,
            "requests refused under a budget (at most one line per code every {} s)",
            INTERVAL.as_secs()
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_line_per_code_per_interval_carrying_the_count() {
        let mut c = Counts {
            by_code: HashMap::new(),
        };
        let t0 = Instant::now();
        let (a, b) = (ErrorCode::TooManySessions, ErrorCode::QueueFull);
        assert_eq!(count(&mut c, a, t0), Some(1));
        for k in 1..=5 {
            assert_eq!(count(&mut c, a, t0 + Duration::from_millis(k)), None);
        }
        // Another code has its own interval.
        assert_eq!(count(&mut c, b, t0), Some(1));
        // The next line of the first reports the five held back and this one.
        assert_eq!(count(&mut c, a, t0 + INTERVAL), Some(6));
    }
}
