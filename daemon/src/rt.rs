//! Real-time set-up: memory locking, SCHED_FIFO, CPU pinning and a
//! pre-faulted stack, with errors that say which privilege is missing and
//! how to grant it.

use thread_priority::{
    NormalThreadSchedulePolicy, RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue,
    ThreadSchedulePolicy, set_thread_priority_and_policy, thread_native_id,
};

/// How to grant the privileges, for the error messages.
pub const HOW_TO_GRANT: &str = "run felbrake under the shipped systemd unit (systemd/felbrake.service: \
    LimitRTPRIO=99, LimitMEMLOCK=infinity, AmbientCapabilities=CAP_SYS_NICE CAP_IPC_LOCK), or give the \
    binary the capabilities (setcap cap_sys_nice,cap_ipc_lock+ep /usr/bin/felbrake), or raise the \
    limits for its user (/etc/security/limits.conf: `felbrake - rtprio 99` and `felbrake - memlock unlimited`); \
    to run without real time, set loop.allow_non_realtime = true";

/// A real-time facility the process may not use.
#[derive(Debug, thiserror::Error)]
pub enum RtError {
    /// mlockall failed.
    #[error(
        "cannot lock memory (mlockall: {0}): needs CAP_IPC_LOCK or an RLIMIT_MEMLOCK as large as the process; {HOW_TO_GRANT}"
    )]
    LockMemory(std::io::Error),
    /// SCHED_FIFO could not be set.
    #[error(
        "cannot use SCHED_FIFO priority {priority} ({reason}): needs CAP_SYS_NICE or RLIMIT_RTPRIO >= {priority}; {HOW_TO_GRANT}"
    )]
    Fifo {
        /// The priority asked for.
        priority: u8,
        /// What the system said.
        reason: String,
    },
    /// The thread could not be put in the background.
    #[error("cannot lower the thread's priority: {0}")]
    Background(String),
    /// The thread could not be pinned.
    #[error("cannot pin the control thread to CPU {cpu}: {source}")]
    Affinity {
        /// The CPU.
        cpu: usize,
        /// What the system said.
        source: std::io::Error,
    },
}

/// Locks all current and future memory of the process.
///
/// mlockall makes every mapped page resident, the free ones included, so
/// the heap that start-up used and freed (a car's DBC files parsed, the
/// weights file read) is given back to the kernel first: 384 KiB of the
/// Toyota's 1 488 KiB heap in the test VM.
pub fn lock_memory() -> Result<(), RtError> {
    use nix::sys::mman::{MlockAllFlags, mlockall};
    release_free_heap();
    mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE)
        .map_err(|e| RtError::LockMemory(e.into()))
}

/// Returns the free memory at the top of the heap, and whole free pages
/// within it, to the kernel (glibc's malloc_trim).
#[allow(unsafe_code)]
fn release_free_heap() {
    #[cfg(target_env = "gnu")]
    // SAFETY: malloc_trim only rearranges the allocator's own free lists;
    // no pointer that Rust holds is affected.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// Puts the calling thread under SCHED_FIFO at `priority`.
pub fn set_fifo(priority: u8) -> Result<(), RtError> {
    let value = ThreadPriorityValue::try_from(priority).map_err(|e| RtError::Fifo {
        priority,
        reason: e.to_string(),
    })?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| RtError::Fifo {
        priority,
        reason: reason(e),
    })
}

/// What the system said, as its error message rather than a bare errno.
fn reason(e: thread_priority::Error) -> String {
    match e {
        thread_priority::Error::OS(errno) => std::io::Error::from_raw_os_error(errno).to_string(),
        other => other.to_string(),
    }
}

/// Puts the calling thread under SCHED_OTHER at nice 19: work that must
/// never delay a real-time thread it shares a CPU with (a thread inherits
/// its creator's policy). Lowering one's own priority needs no privilege.
pub fn set_background() -> Result<(), RtError> {
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Min,
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other),
    )
    .map_err(|e| RtError::Background(reason(e)))
}

/// Whether this process may run on `cpu` (its affinity mask, which also
/// leaves out CPUs the machine does not have); `None` if it cannot be read.
pub fn cpu_allowed(cpu: usize) -> Option<bool> {
    use nix::sched::sched_getaffinity;
    let set = sched_getaffinity(nix::unistd::Pid::from_raw(0)).ok()?;
    // Beyond the set's size: a CPU no process can be given.
    Some(set.is_set(cpu).unwrap_or(false))
}

/// Pins the calling thread to one CPU.
pub fn pin_to_cpu(cpu: usize) -> Result<(), RtError> {
    use nix::sched::{CpuSet, sched_setaffinity};
    let affinity = |e: nix::errno::Errno| RtError::Affinity {
        cpu,
        source: e.into(),
    };
    let mut set = CpuSet::new();
    set.set(cpu).map_err(affinity)?;
    sched_setaffinity(nix::unistd::Pid::from_raw(0), &set).map_err(affinity)
}

/// A request that the CPUs stay out of deep idle states, held while the
/// value is alive (the kernel's PM QoS interface, /dev/cpu_dma_latency).
/// Waking from a deep C-state costs the loop tens to hundreds of
/// microseconds; cyclictest makes the same request.
#[derive(Debug)]
pub struct DmaLatency(#[allow(dead_code)] std::fs::File);

/// Asks for a CPU wake-up latency of at most `us` microseconds.
pub fn hold_cpu_dma_latency(us: u32) -> Result<DmaLatency, std::io::Error> {
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")?;
    f.write_all(&(us as i32).to_ne_bytes())?;
    Ok(DmaLatency(f))
}

/// How to let an unprivileged felbrake hold /dev/cpu_dma_latency.
pub const HOW_TO_GRANT_DMA_LATENCY: &str = "/dev/cpu_dma_latency is root's: install \
    systemd/60-felbrake.rules (udev: group felbrake may write it), or set \
    loop.cpu_dma_latency_us = -1 to leave the CPU idle states alone";

/// Touches `bytes` of stack so that the pages exist (and, after mlockall,
/// stay resident) before the loop needs them.
#[inline(never)]
pub fn prefault_stack(bytes: usize) {
    const CHUNK: usize = 16 * 1024;
    fn touch(left: usize) {
        let mut buf = [0u8; CHUNK];
        // One write per page; black_box keeps the writes, as it may read
        // them.
        for i in (0..CHUNK).step_by(4096) {
            buf[i] = 1;
        }
        if left > CHUNK {
            touch(left - CHUNK);
        }
        std::hint::black_box(&mut buf);
    }
    touch(bytes);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_messages_name_the_privilege_and_the_remedy() {
        let e = RtError::Fifo {
            priority: 80,
            reason: "EPERM".into(),
        }
        .to_string();
        assert!(
            e.contains("CAP_SYS_NICE")
                && e.contains("LimitRTPRIO")
                && e.contains("allow_non_realtime"),
            "{e}"
        );
        let e = RtError::LockMemory(std::io::Error::from_raw_os_error(libc::EPERM)).to_string();
        assert!(
            e.contains("CAP_IPC_LOCK") && e.contains("LimitMEMLOCK"),
            "{e}"
        );
    }

    #[test]
    fn a_background_thread_leaves_fifo_for_other_at_nice_19() {
        // Root here may take FIFO first (as `chrt -f` does to a player); an
        // ordinary user starts under OTHER and only its nice changes.
        std::thread::spawn(|| {
            let _ = set_fifo(10);
            set_background().expect("lowering one's own priority needs no privilege");
            let policy = thread_priority::thread_schedule_policy().expect("policy");
            assert_eq!(
                policy,
                ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other)
            );
            // proc(5): field 19 of the thread's stat is its nice value.
            let stat = std::fs::read_to_string("/proc/thread-self/stat").expect("stat");
            let after_name = &stat[stat.rfind(')').expect("a name") + 2..];
            let nice = after_name.split(' ').nth(19 - 3).expect("field 19");
            assert_eq!(nice, "19");
        })
        .join()
        .expect("the thread ran its checks");
    }

    #[test]
    fn prefaulting_returns() {
        prefault_stack(256 * 1024);
    }
}
