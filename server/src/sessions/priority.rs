//! The priority of a session thread: a leaf the shards and the optimal-play workers share.

/// The calling thread yields the cores to every other thread of the process: `nice` (19, the
/// lowest priority, for the machine shard), where the operating system allows it; 0 leaves it
/// as it is.
pub(super) fn lower(nice: i32) {
    #[cfg(target_os = "linux")]
    if nice > 0
        && let Err(e) =
            rustix::process::setpriority_process(Some(rustix::thread::gettid()), nice.min(19))
    {
        tracing::warn!(error = %e, "the machine sessions run at the normal priority");
    }
    #[cfg(not(target_os = "linux"))]
    let _ = nice;
}
