//! Budgets of the shell as pure rules given the time, like `sessions/keys.rs`: a token bucket
//! (rematches of a session, policies stored per client), a sliding count (games a machine-only
//! session may store per minute), and the free-space rule of the data directory. The async
//! code that feeds them the clock lives where they are used; nothing here reads a clock.

use std::collections::HashMap;
use std::hash::Hash;
use std::time::{Duration, Instant};

use crate::game::{InvalidScenario, Scenario};

/// What one scenario may ask of this server: steps per episode and players. Checked wherever a
/// scenario comes in (sessions, jobs), with the field named in the refusal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScenarioBudget {
    /// `time_limit / dt`, at most.
    pub max_episode_steps: u64,
    /// Players in one scenario, at most.
    pub max_players: usize,
    /// Rules of one player's rule base, at most: what a FACL player costs in memory, in time
    /// per step and in bytes stored grows with it.
    pub max_rules: usize,
}

impl Default for ScenarioBudget {
    fn default() -> Self {
        // The paper's episodes are 6,000 steps and its games have 3 players; its invader has
        // 24,010 rules, a guard with the distance input 3,430.
        Self {
            max_episode_steps: 100_000,
            max_players: 16,
            max_rules: 100_000,
        }
    }
}

impl ScenarioBudget {
    pub fn check(&self, s: &Scenario) -> Result<(), InvalidScenario> {
        check_name(s.name()).map_err(|reason| InvalidScenario {
            field: "name".into(),
            reason,
        })?;
        s.check_episode_steps(self.max_episode_steps)?;
        s.check_players(self.max_players)?;
        s.check_rules(self.max_rules)
    }
}

/// Characters of a name (a scenario's, as the server lists and stores it), at most.
pub const MAX_NAME_CHARS: usize = 64;

/// A name the server stores and shows: 1 to [`MAX_NAME_CHARS`] letters, digits, spaces, `.`,
/// `_` and `-` (nothing a path, a page or a log line could take for something else).
pub fn check_name(name: &str) -> Result<(), String> {
    let ok = |c: char| c.is_ascii_alphanumeric() || matches!(c, ' ' | '.' | '_' | '-');
    if name.is_empty() || name.chars().count() > MAX_NAME_CHARS || !name.chars().all(ok) {
        return Err(format!(
            "{name:.80?} must be 1 to {MAX_NAME_CHARS} letters, digits, spaces, '.', '_' or '-'"
        ));
    }
    Ok(())
}

/// A free text the server stores and shows (a label, an override): at most `max` characters,
/// no control characters and no format characters (Unicode's category Cf: the bidi controls
/// such as U+202E, which make a page show text in another order than it is, and the zero-width
/// characters, which make two texts that look alike differ); the refusal names `field`.
pub fn check_text(field: &str, text: &str, max: usize) -> Result<(), String> {
    use unicode_properties::{GeneralCategory, UnicodeGeneralCategory};
    let n = text.chars().count();
    if n > max {
        return Err(format!("{field}: {n} characters; at most {max}"));
    }
    if text.chars().any(char::is_control) {
        return Err(format!("{field}: control characters are not allowed"));
    }
    if let Some(c) = text
        .chars()
        .find(|c| c.general_category() == GeneralCategory::Format)
    {
        return Err(format!(
            "{field}: format characters (bidi controls, zero-width characters) are not allowed: U+{:04X}",
            c as u32
        ));
    }
    Ok(())
}

/// The bytes a stored policy of `rules` rules takes at most: its JSON (as the store writes
/// it), an actor and a critic weight a rule, each at most 24 characters (the longest shortest
/// round-trip form of an f64, such as `-2.2250738585072014e-308`) and a comma, and 1 KiB for
/// its inputs and the rest. Learned weights come close to it (about 19 characters each);
/// zeros take far less.
pub fn policy_bytes(rules: usize) -> u64 {
    1024 + 50 * rules as u64
}

/// Which stored policies to delete so that all of them take at most `max_bytes`: of those a
/// client stored (uploads and saved session slots) and nothing uses (`in_use`: named by a job,
/// a live session or the default guards), the oldest first, until the rest fit. A job's
/// policies are never among them (a job is kept, and its policies with it); nothing is when
/// the store is within its total. `policies` is oldest first, with each one's stored bytes.
pub fn policies_to_prune(
    policies: &[(proto::api::PolicyInfo, u64)],
    in_use: &std::collections::HashSet<String>,
    max_bytes: u64,
) -> Vec<String> {
    use proto::api::PolicySource;
    let mut total: u64 = policies.iter().map(|(_, b)| b).sum();
    let mut out = Vec::new();
    for (p, bytes) in policies {
        if total <= max_bytes {
            break;
        }
        let clients = matches!(p.source, PolicySource::Upload | PolicySource::Session);
        if clients && !in_use.contains(&p.id) {
            out.push(p.id.clone());
            total -= bytes;
        }
    }
    out
}

/// What one address may store of policies an hour: a count and bytes, both as token buckets
/// refilled over the hour, taken together or not at all.
#[derive(Debug)]
pub struct PolicyQuota {
    count: KeyedBuckets<std::net::IpAddr>,
    bytes: KeyedBuckets<std::net::IpAddr>,
}

/// Why the policy quota refused: which of its two budgets, and when enough is back.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QuotaOver {
    Count(Duration),
    Bytes(Duration),
}

impl PolicyQuota {
    pub fn new(per_hour: u32, bytes_per_hour: u64) -> Self {
        let (n, b) = (f64::from(per_hour), bytes_per_hour as f64);
        Self {
            count: KeyedBuckets::new(n / 3600.0, n, 100_000),
            bytes: KeyedBuckets::new(b / 3600.0, b, 100_000),
        }
    }

    /// Takes `n` policies of at most `bytes` in all from `key`'s quota, or nothing.
    pub fn take(
        &mut self,
        key: &std::net::IpAddr,
        n: usize,
        bytes: u64,
        now: Instant,
    ) -> Result<(), QuotaOver> {
        let bytes = usize::try_from(bytes).unwrap_or(usize::MAX);
        self.count.check_n(key, n, now).map_err(QuotaOver::Count)?;
        self.bytes
            .check_n(key, bytes, now)
            .map_err(QuotaOver::Bytes)?;
        self.count.take_n(key, n, now).map_err(QuotaOver::Count)?;
        self.bytes.take_n(key, bytes, now).map_err(QuotaOver::Bytes)
    }
}

/// A token bucket: `rate` tokens a second, holding at most `burst`; it starts full.
#[derive(Debug, Clone)]
pub struct TokenBucket {
    rate: f64,
    burst: f64,
    tokens: f64,
    last: Instant,
}

impl TokenBucket {
    pub fn new(rate: f64, burst: f64, now: Instant) -> Self {
        Self {
            rate,
            burst,
            tokens: burst,
            last: now,
        }
    }

    fn refill(&mut self, now: Instant) {
        let dt = now.saturating_duration_since(self.last).as_secs_f64();
        self.tokens = (self.tokens + dt * self.rate).min(self.burst);
        self.last = now;
    }

    /// Takes one token, or says how long until one is there.
    pub fn take(&mut self, now: Instant) -> Result<(), Duration> {
        self.take_n(1, now)
    }

    /// Takes `n` tokens at once, or none and says how long until `n` are there (forever, as
    /// 1e9 s, when `n` is more than the bucket holds).
    pub fn take_n(&mut self, n: usize, now: Instant) -> Result<(), Duration> {
        self.check_n(n, now)?;
        self.tokens -= n as f64;
        Ok(())
    }

    /// Whether `n` tokens are there at `now`, taking none: the wait as [`Self::take_n`] says it.
    pub fn check_n(&mut self, n: usize, now: Instant) -> Result<(), Duration> {
        self.refill(now);
        let n = n as f64;
        if self.tokens >= n {
            return Ok(());
        }
        let wait = if self.rate > 0.0 && n <= self.burst {
            (n - self.tokens) / self.rate
        } else {
            f64::INFINITY
        };
        Err(Duration::from_secs_f64(wait.min(1e9)))
    }

    /// Whether the bucket is full at `now`: a full bucket carries no state worth keeping.
    pub fn is_full(&mut self, now: Instant) -> bool {
        self.refill(now);
        self.tokens >= self.burst
    }
}

/// One token bucket per key (a client address), the map bounded: when it holds `max_keys`
/// buckets, full ones are forgotten first, and a key that finds no room is refused (its wait is
/// one token's time), so a flood of addresses cannot grow memory without bound.
#[derive(Debug)]
pub struct KeyedBuckets<K> {
    rate: f64,
    burst: f64,
    max_keys: usize,
    buckets: HashMap<K, TokenBucket>,
}

impl<K: Hash + Eq + Clone> KeyedBuckets<K> {
    pub fn new(rate: f64, burst: f64, max_keys: usize) -> Self {
        Self {
            rate,
            burst,
            max_keys,
            buckets: HashMap::new(),
        }
    }

    /// Takes one token of `key`'s bucket.
    pub fn take(&mut self, key: &K, now: Instant) -> Result<(), Duration> {
        self.take_n(key, 1, now)
    }

    /// Takes `n` tokens of `key`'s bucket at once, or none.
    pub fn take_n(&mut self, key: &K, n: usize, now: Instant) -> Result<(), Duration> {
        if !self.buckets.contains_key(key) && self.buckets.len() >= self.max_keys {
            self.buckets.retain(|_, b| !b.is_full(now));
            if self.buckets.len() >= self.max_keys {
                return Err(Duration::from_secs_f64(1.0 / self.rate.max(1e-9)));
            }
        }
        self.buckets
            .entry(key.clone())
            .or_insert_with(|| TokenBucket::new(self.rate, self.burst, now))
            .take_n(n, now)
    }

    /// Whether `n` tokens of `key`'s bucket are there at `now`, taking none (a key without a
    /// bucket has a full one).
    pub fn check_n(&mut self, key: &K, n: usize, now: Instant) -> Result<(), Duration> {
        match self.buckets.get_mut(key) {
            Some(b) => b.check_n(n, now),
            None => TokenBucket::new(self.rate, self.burst, now).check_n(n, now),
        }
    }

    /// The most tokens a key holds: the limit to name in a refusal.
    pub fn burst(&self) -> f64 {
        self.burst
    }
}

/// At most `max` events in any `window`: the times of the last `max` events are kept.
#[derive(Debug, Clone)]
pub struct SlidingCount {
    max: usize,
    window: Duration,
    times: std::collections::VecDeque<Instant>,
}

impl SlidingCount {
    pub fn new(max: usize, window: Duration) -> Self {
        Self {
            max,
            window,
            times: std::collections::VecDeque::with_capacity(max.min(1024)),
        }
    }

    /// The most events a window admits.
    pub fn max(&self) -> usize {
        self.max
    }

    /// Counts one event at `now` if fewer than `max` happened in the window before it.
    pub fn admit(&mut self, now: Instant) -> bool {
        while self
            .times
            .front()
            .is_some_and(|&t| now.saturating_duration_since(t) >= self.window)
        {
            self.times.pop_front();
        }
        if self.times.len() >= self.max {
            return false;
        }
        self.times.push_back(now);
        true
    }
}

/// The free-space rule of the data directory: writes are refused while fewer than `min_free`
/// bytes are free. A reading is reused for `refresh`, so a flood of writes costs one `statvfs`
/// a second.
#[derive(Debug, Clone)]
pub struct FreeSpace {
    min_free: u64,
    refresh: Duration,
    last: Option<(Instant, u64)>,
}

impl FreeSpace {
    pub fn new(min_free: u64, refresh: Duration) -> Self {
        Self {
            min_free,
            refresh,
            last: None,
        }
    }

    /// Whether a new reading is due at `now`.
    pub fn stale(&self, now: Instant) -> bool {
        self.last
            .is_none_or(|(t, _)| now.saturating_duration_since(t) >= self.refresh)
    }

    pub fn record(&mut self, now: Instant, free: u64) {
        self.last = Some((now, free));
    }

    /// The last reading: `Err(free)` when it is under the threshold.
    pub fn check(&self) -> Result<u64, u64> {
        match self.last {
            Some((_, free)) if free < self.min_free => Err(free),
            Some((_, free)) => Ok(free),
            None => Ok(u64::MAX),
        }
    }

    pub fn min_free(&self) -> u64 {
        self.min_free
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_policy_quota_counts_policies_and_bytes_and_takes_both_or_neither() {
        let t0 = Instant::now();
        let (a, b): (std::net::IpAddr, std::net::IpAddr) =
            ("127.0.0.2".parse().unwrap(), "127.0.0.3".parse().unwrap());
        let mb = 1u64 << 20;
        let mut q = PolicyQuota::new(200, 50 * mb);
        // Three policies of 20 MiB: the third is over the bytes, and takes no count either.
        assert_eq!(q.take(&a, 1, 20 * mb, t0), Ok(()));
        assert_eq!(q.take(&a, 1, 20 * mb, t0), Ok(()));
        let Err(QuotaOver::Bytes(wait)) = q.take(&a, 1, 20 * mb, t0) else {
            panic!("not refused by bytes")
        };
        // 10 MiB are there; 10 more come back in 10/50 of an hour.
        assert!((wait.as_secs_f64() - 720.0).abs() < 1.0, "{wait:?}");
        for _ in 0..198 {
            assert_eq!(q.take(&a, 1, 1, t0), Ok(()));
        }
        assert!(matches!(q.take(&a, 1, 1, t0), Err(QuotaOver::Count(_))));
        // Another address has its own quota.
        assert_eq!(q.take(&b, 1, 50 * mb, t0), Ok(()));
        // Both come back over the hour.
        let later = t0 + Duration::from_secs(3600);
        assert_eq!(q.take(&a, 200, 50 * mb, later), Ok(()));
    }

    #[test]
    fn the_oldest_unused_client_policies_go_until_the_rest_fit() {
        use proto::api::{PolicyInfo, PolicySource};
        let p = |id: &str, source: PolicySource| PolicyInfo {
            id: id.into(),
            role: proto::Role::Guard,
            slot: 0,
            scenario: "paper-two-guards".into(),
            job: None,
            trial: None,
            payoff: None,
            source,
            parent: None,
            claimed: false,
            rules: 490,
            created_ms: 0,
            level: None,
        };
        // Oldest first: a job's, an upload a session plays, then three uploads and a save.
        let policies = vec![
            (p("job", PolicySource::Job), 100),
            (p("played", PolicySource::Upload), 100),
            (p("u1", PolicySource::Upload), 100),
            (p("saved", PolicySource::Session), 100),
            (p("u2", PolicySource::Upload), 100),
            (p("u3", PolicySource::Upload), 100),
        ];
        let in_use: std::collections::HashSet<String> = ["played".to_owned()].into();
        assert!(
            policies_to_prune(&policies, &in_use, 600).is_empty(),
            "within the total"
        );
        assert_eq!(policies_to_prune(&policies, &in_use, 450), ["u1", "saved"]);
        // However small the total, the job's and the one in use stay.
        assert_eq!(
            policies_to_prune(&policies, &in_use, 0),
            ["u1", "saved", "u2", "u3"]
        );
    }

    #[test]
    fn a_policy_s_stored_bytes_are_bounded_by_its_rules() {
        // The longest f64 of serde_json's shortest round trip, and a comma.
        let longest = serde_json::to_string(&-2.2250738585072014e-308_f64).unwrap();
        assert_eq!(longest.len(), 24);
        let p = proto::PlayerPolicy {
            slot: 2,
            role: proto::Role::Invader,
            inputs: vec![],
            frame: None,
            teacher: None,
            actor: vec![-2.2250738585072014e-308; 1000],
            critic: vec![-1.7976931348623157e308; 1000],
        };
        let stored = serde_json::to_string(&p).unwrap().len() as u64;
        assert!(stored <= policy_bytes(1000), "{stored}");
        assert!(
            stored > policy_bytes(1000) * 9 / 10,
            "{stored}: the bound is close"
        );
    }

    #[test]
    fn a_shown_text_refuses_controls_and_format_characters() {
        assert_eq!(
            check_text("label", "Guards, try 3 (\u{e9}t\u{e9})", 200),
            Ok(())
        );
        assert!(
            check_text("label", "abc", 2)
                .unwrap_err()
                .contains("at most 2")
        );
        assert!(
            check_text("label", "a\nb", 200)
                .unwrap_err()
                .contains("control")
        );
        for (c, code) in [
            ('\u{202e}', "U+202E"),
            ('\u{200b}', "U+200B"),
            ('\u{2066}', "U+2066"),
            ('\u{feff}', "U+FEFF"),
        ] {
            let e = check_text("label", &format!("ok{c}gnp.exe"), 200).unwrap_err();
            assert!(
                e.starts_with("label: format characters") && e.ends_with(code),
                "{e}"
            );
        }
    }

    #[test]
    fn a_bucket_gives_its_burst_then_one_token_per_period_and_says_how_long_to_wait() {
        let t0 = Instant::now();
        let mut b = TokenBucket::new(2.0, 3.0, t0);
        for _ in 0..3 {
            assert!(b.take(t0).is_ok());
        }
        let wait = b.take(t0).unwrap_err();
        assert!((wait.as_secs_f64() - 0.5).abs() < 1e-9, "{wait:?}");
        // Half a token after 0.25 s: still 0.25 s to wait.
        let wait = b.take(t0 + Duration::from_millis(250)).unwrap_err();
        assert!((wait.as_secs_f64() - 0.25).abs() < 1e-9, "{wait:?}");
        assert!(b.take(t0 + Duration::from_millis(500)).is_ok());
        // Long idle refills to the burst, no further.
        let later = t0 + Duration::from_secs(100);
        assert!(b.is_full(later));
        for _ in 0..3 {
            assert!(b.take(later).is_ok());
        }
        assert!(b.take(later).is_err());
    }

    #[test]
    fn keyed_buckets_are_per_key_and_bounded_in_number() {
        let t0 = Instant::now();
        let mut k = KeyedBuckets::new(1.0, 2.0, 2);
        assert!(k.take(&"a", t0).is_ok());
        assert!(k.take(&"a", t0).is_ok());
        assert!(k.take(&"a", t0).is_err());
        assert!(k.take(&"b", t0).is_ok());
        // The map is full of buckets in use: a third key waits.
        assert!(k.take(&"c", t0).is_err());
        // Once the others have refilled they are forgotten and make room.
        let later = t0 + Duration::from_secs(10);
        assert!(k.take(&"c", later).is_ok());
        assert!(k.buckets.len() <= 2);
    }

    #[test]
    fn a_sliding_count_admits_max_per_window() {
        let t0 = Instant::now();
        let mut c = SlidingCount::new(3, Duration::from_secs(60));
        for i in 0..3 {
            assert!(c.admit(t0 + Duration::from_secs(i)));
        }
        assert!(!c.admit(t0 + Duration::from_secs(30)));
        // The first event leaves the window at 60 s: one more fits.
        assert!(c.admit(t0 + Duration::from_secs(60)));
        assert!(!c.admit(t0 + Duration::from_secs(60)));
    }

    #[test]
    fn free_space_refuses_under_the_threshold_and_is_read_once_per_refresh() {
        let t0 = Instant::now();
        let mut f = FreeSpace::new(1000, Duration::from_secs(1));
        assert!(f.stale(t0));
        f.record(t0, 5000);
        assert_eq!(f.check(), Ok(5000));
        assert!(!f.stale(t0 + Duration::from_millis(999)));
        assert!(f.stale(t0 + Duration::from_secs(1)));
        f.record(t0 + Duration::from_secs(1), 999);
        assert_eq!(f.check(), Err(999));
    }
}
