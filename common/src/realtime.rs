//! Optional real-time settings of a process: CPU affinity, SCHED_FIFO, mlockall.

use serde::{Deserialize, Serialize};

/// The real-time settings of a process (the configuration's `[realtime]` table).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority 1–99; 0 keeps the normal policy.
    pub fifo_priority: u8,
    /// Pin both processes to `cpu`.
    pub pin_cpu: bool,
    pub cpu: usize,
    /// The controller's own CPU (when pinned): `None` puts it on `cpu` beside the plant.
    pub controller_cpu: Option<usize>,
    /// The controller busy-polls for the state this many µs before the state is expected
    /// (one period after the last), and at most as long after; 0 is off.
    pub controller_spin_us: u64,
    pub mlockall: bool,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self {
            fifo_priority: 0,
            pin_cpu: true,
            cpu: 0,
            controller_cpu: None,
            controller_spin_us: 0,
            mlockall: false,
        }
    }
}

impl RealtimeConfig {
    /// The settings of the controller's loop: those of the plant, on `controller_cpu`
    /// when one is set, and under SCHED_FIFO one priority below the plant's
    /// ([`RealtimeConfig::controller_fifo_priority`]).
    pub fn for_controller(&self) -> RealtimeConfig {
        RealtimeConfig {
            cpu: self.controller_cpu.unwrap_or(self.cpu),
            fifo_priority: self.controller_fifo_priority(),
            ..self.clone()
        }
    }

    /// The controller's SCHED_FIFO priority: one below the plant's `fifo_priority` (0: the
    /// normal policy, for both; at 1, both run at 1, the lowest there is).
    ///
    /// The plant holds the clock, so it comes first. Two threads of one SCHED_FIFO
    /// priority on one CPU never preempt each other: at equal priorities the control the
    /// controller publishes waits, unread, until the controller has also published its
    /// telemetry row and gone back to wait, and that wait is counted in the round trip.
    /// One priority lower, the plant takes the control the moment it is sent, and the
    /// controller does what is left of its tick while the plant waits for its next
    /// deadline. The other way round (the plant publishes the state and the controller is
    /// woken) the plant goes on only to its wait for the control, so nothing is lost there.
    pub fn controller_fifo_priority(&self) -> u8 {
        match self.fifo_priority {
            0 | 1 => self.fifo_priority,
            p => p - 1,
        }
    }
}

/// Applies what `config` asks for to the calling thread's process. Returns one sentence
/// per setting that could not be applied (the process runs anyway, and says so once).
pub fn apply(config: &RealtimeConfig) -> Vec<String> {
    let mut refused = Vec::new();
    // Linux delays timer wake-ups of normal threads by up to 50 µs to batch them; a 1 kHz
    // loop wants its deadline, not a batch.
    // SAFETY: PR_SET_TIMERSLACK takes one integer argument (nanoseconds).
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
    // cpu_set_t holds CPU_SETSIZE CPUs; CPU_SET past it would index out of bounds.
    let set_size = 8 * std::mem::size_of::<libc::cpu_set_t>();
    if config.pin_cpu && config.cpu >= set_size {
        refused.push(format!(
            "cannot pin to CPU {} (realtime.cpu): beyond the {set_size} CPUs an affinity mask \
             holds; running unpinned",
            config.cpu
        ));
    } else if config.pin_cpu {
        // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET writes within it.
        let rc = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(config.cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if rc != 0 {
            refused.push(format!(
                "cannot pin to CPU {} (realtime.cpu): {}; running unpinned",
                config.cpu,
                std::io::Error::last_os_error()
            ));
        }
    }
    if config.fifo_priority > 0 {
        let param = libc::sched_param {
            sched_priority: i32::from(config.fifo_priority),
        };
        // SAFETY: `param` is a valid sched_param for the calling thread (pid 0).
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc != 0 {
            refused.push(format!(
                "cannot use SCHED_FIFO priority {} (realtime.fifo-priority, or one below it \
                 for the controller): {}; running with the normal policy",
                config.fifo_priority,
                std::io::Error::last_os_error()
            ));
        }
    }
    if config.mlockall {
        // SAFETY: mlockall takes flags only.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc != 0 {
            refused.push(format!(
                "cannot lock memory (realtime.mlockall): {}; running unlocked",
                std::io::Error::last_os_error()
            ));
        }
    }
    refused
}

/// Keeps a helper thread of a real-time process (the controller's command thread) off the
/// loop's way: the normal policy at nice 10 even when the process runs SCHED_FIFO, and,
/// when the process is pinned and another CPU exists, every CPU but the loop's. Applies
/// to the calling thread only; what cannot be applied is left as it is.
pub fn apply_to_helper_thread(config: &RealtimeConfig) {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pid 0 is the calling thread; SCHED_OTHER takes priority 0.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
    // SAFETY: gettid has no preconditions; setpriority on our own thread id.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, 10);
    }
    if config.pin_cpu {
        avoid_cpus(&[config.cpu]);
    }
}

/// The calling thread's CPU affinity, to give back later to what it starts.
pub fn current_affinity() -> Option<libc::cpu_set_t> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set, and sched_getaffinity writes at
    // most its size into it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        let rc = libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set);
        (rc == 0).then_some(set)
    }
}

/// Sets the calling thread's CPU affinity; false if the kernel refused it.
pub fn set_affinity(set: &libc::cpu_set_t) -> bool {
    // SAFETY: `set` is a valid cpu_set_t of the size passed (pid 0: the calling thread).
    unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), set) == 0 }
}

/// The CPUs a pinned loop runs on: the plant's `cpu` and the controller's own, if it has
/// one. Empty when the loop is not pinned.
pub fn loop_cpus(config: &RealtimeConfig) -> Vec<usize> {
    if !config.pin_cpu {
        return Vec::new();
    }
    let mut cpus = vec![config.cpu];
    cpus.extend(config.controller_cpu.filter(|&c| c != config.cpu));
    cpus
}

/// Keeps the calling thread on every online CPU but `cpus`, when at least one other CPU
/// is online; returns whether it did. (What cannot be applied is left as it is.)
pub fn avoid_cpus(cpus: &[usize]) -> bool {
    // SAFETY: sysconf has no preconditions.
    let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    let set_size = 8 * std::mem::size_of::<libc::cpu_set_t>();
    let online = usize::try_from(online).unwrap_or(1).min(set_size);
    let others: Vec<usize> = (0..online).filter(|c| !cpus.contains(c)).collect();
    if cpus.is_empty() || others.is_empty() {
        return false;
    }
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET writes within it (every
    // index is below `online` ≤ CPU_SETSIZE).
    let set = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &cpu in &others {
            libc::CPU_SET(cpu, &mut set);
        }
        set
    };
    set_affinity(&set)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn under_sched_fifo_the_controller_runs_one_priority_below_the_plant_on_its_own_cpu() {
        let plant = RealtimeConfig {
            fifo_priority: 80,
            controller_cpu: Some(1),
            controller_spin_us: 100,
            ..RealtimeConfig::default()
        };
        let controller = plant.for_controller();
        assert_eq!(controller.fifo_priority, 79);
        assert_eq!(controller.cpu, 1);
        assert_eq!(controller.controller_spin_us, 100);
        // The normal policy stays the normal policy; 1 is the lowest SCHED_FIFO priority.
        for (plant_priority, controller_priority) in [(0, 0), (1, 1), (2, 1), (99, 98)] {
            let config = RealtimeConfig {
                fifo_priority: plant_priority,
                ..RealtimeConfig::default()
            };
            assert_eq!(config.controller_fifo_priority(), controller_priority);
            assert_eq!(config.for_controller().cpu, 0);
        }
    }

    fn has(set: &libc::cpu_set_t, cpu: usize) -> bool {
        // SAFETY: CPU_ISSET reads within the set (cpu < CPU_SETSIZE).
        unsafe { libc::CPU_ISSET(cpu, set) }
    }

    #[test]
    fn a_thread_kept_off_the_loops_cpus_runs_on_the_others_and_gets_its_affinity_back() {
        let config = RealtimeConfig {
            controller_cpu: Some(1),
            ..RealtimeConfig::default()
        };
        assert_eq!(loop_cpus(&config), vec![0, 1]);
        assert_eq!(
            loop_cpus(&RealtimeConfig {
                pin_cpu: false,
                ..config.clone()
            }),
            Vec::<usize>::new()
        );
        // In a thread of its own: affinity is per thread, and the test's must not change.
        std::thread::spawn(|| {
            let Some(before) = current_affinity() else {
                return;
            };
            // SAFETY: sysconf has no preconditions.
            let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) }.max(1) as usize;
            let allowed: Vec<usize> = (0..online).filter(|&c| has(&before, c)).collect();
            let kept = avoid_cpus(&[0]);
            let now = current_affinity().unwrap_or(before);
            if online > 1 && allowed.iter().any(|&c| c != 0) {
                assert!(kept, "kept off CPU 0 with {online} CPUs online");
                assert!(!has(&now, 0));
            }
            // Every CPU is the loop's: nothing to move to, nothing changes.
            let all: Vec<usize> = (0..online).collect();
            assert!(!avoid_cpus(&all));
            assert!(set_affinity(&before));
            let back = current_affinity().unwrap_or(now);
            assert!(allowed.iter().all(|&c| has(&back, c)));
        })
        .join()
        .unwrap();
    }
}
