//! Identifiers, secrets and wall-clock time for the shell (never used by the core).

/// `prefix-` followed by 16 random hex digits (64 bits: ids are names, not secrets).
pub fn new_id(prefix: &str) -> String {
    format!("{prefix}-{}", random_hex(8))
}

/// A slot token: 128 random bits from the operating system, hex.
pub fn new_token() -> String {
    random_hex(16)
}

fn random_hex(bytes: usize) -> String {
    let mut buf = vec![0u8; bytes];
    getrandom::fill(&mut buf).expect("the operating system's random source is available");
    buf.iter().map(|b| format!("{b:02x}")).collect()
}

/// A 64-bit seed from the operating system, for live sessions' exploration.
pub fn random_seed() -> u64 {
    let mut buf = [0u8; 8];
    getrandom::fill(&mut buf).expect("the operating system's random source is available");
    u64::from_le_bytes(buf)
}

/// Milliseconds since the Unix epoch.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as i64)
}

/// Compares two secrets in time independent of where they differ.
pub fn secrets_equal(a: &str, b: &str) -> bool {
    a.len() == b.len()
        && a.bytes()
            .zip(b.bytes())
            .fold(0u8, |acc, (x, y)| acc | (x ^ y))
            == 0
}
