//! Threads whose work can wait: recording and drawing must never take a core from detection,
//! which sets the Fix's latency.

/// The nice value those threads run at (the pipeline's run at the process's own, 0).
const BACKGROUND_NICE: i32 = 10;

/// Lowers the calling thread's scheduling priority (Linux: nice is per thread). Failing to is
/// harmless: the thread then only competes as an equal.
pub fn lower_this_thread() {
    // SAFETY: gettid and setpriority take and return plain integers; this thread's own id.
    unsafe {
        let tid = libc::gettid();
        let _ = libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, BACKGROUND_NICE);
    }
}
