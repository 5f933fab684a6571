//! What the machine this node runs on has, read from the operating system: its memory, the
//! physical memory or its control group's limit when that is lower (a container's
//! `--memory`, a Kubernetes pod's `limits.memory`), which is what the node may really use.

/// Memory assumed where the system says nothing (not Linux, or no `/proc`).
const UNKNOWN: u64 = 4 << 30;

/// The bytes of memory this process may use: `MemTotal` of `/proc/meminfo`, or the cgroup v2
/// (`memory.max`) or v1 (`memory.limit_in_bytes`) limit when lower.
pub fn memory_bytes() -> u64 {
    let physical = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|m| meminfo_total(&m))
        .unwrap_or(UNKNOWN);
    let limit = [
        "/sys/fs/cgroup/memory.max",
        "/sys/fs/cgroup/memory/memory.limit_in_bytes",
    ]
    .iter()
    .filter_map(|p| std::fs::read_to_string(p).ok())
    .filter_map(|s| s.trim().parse::<u64>().ok())
    .min();
    limit.map_or(physical, |l| l.min(physical))
}

/// `MemTotal`, in bytes, of a `/proc/meminfo` text.
fn meminfo_total(meminfo: &str) -> Option<u64> {
    let line = meminfo.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kib.checked_mul(1024)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mem_total_is_read_in_bytes() {
        let m = "MemTotal:       24608012 kB\nMemFree:        23000000 kB\n";
        assert_eq!(meminfo_total(m), Some(24_608_012 * 1024));
        assert_eq!(meminfo_total("MemFree: 1 kB\n"), None);
        assert_eq!(meminfo_total("MemTotal: lots kB\n"), None);
    }

    #[test]
    fn this_machine_has_some_memory() {
        // Between 64 MiB and 64 TiB: the value read, not the fallback's exact 4 GiB, on Linux.
        let m = memory_bytes();
        assert!((64 << 20..64 << 40).contains(&m), "{m}");
    }
}
