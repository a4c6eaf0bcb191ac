//! `[realtime]`: SCHED_FIFO priorities for the IMU reader and the fusion thread, locked
//! memory, CPU affinity, and optionally a CPU wake-up latency bound (PM QoS).
//!
//! Everything here is best effort: a robot laptop without `CAP_SYS_NICE` or `RLIMIT_RTPRIO`
//! (or `LimitMEMLOCK`) still localizes, only with more scheduling jitter, so a setting
//! that is not permitted gives one clear warning naming the setting, the thread and
//! what to grant (`systemd/viwod.service` documents the lines), never a failure.
//! What was applied is logged once per thread at `info`.

use serde::Deserialize;
use viwo_core::config::ConfigProblem;

/// The threads a priority or affinity can be given to.
pub const THREADS: [&str; 4] = ["imu", "wheel", "fusion", "camera"];

/// `[realtime]` in the config.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// Apply the settings below at all (off by default: SCHED_FIFO needs privileges).
    pub enabled: bool,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` at start-up: no page faults on the
    /// IMU → fusion path once running (needs `LimitMEMLOCK=infinity` or
    /// `CAP_IPC_LOCK`).
    pub mlockall: bool,
    /// SCHED_FIFO priority (1–99) of the IMU reader; 0 leaves it SCHED_OTHER.
    pub imu_priority: u8,
    /// SCHED_FIFO priority of the wheel reader; 0 leaves it SCHED_OTHER.
    pub wheel_priority: u8,
    /// SCHED_FIFO priority of the fusion thread; 0 leaves it SCHED_OTHER.
    pub fusion_priority: u8,
    /// CPUs the IMU reader may run on (empty: any).
    pub imu_cpus: Vec<usize>,
    /// CPUs the wheel reader may run on (empty: any).
    pub wheel_cpus: Vec<usize>,
    /// CPUs the fusion thread may run on (empty: any).
    pub fusion_cpus: Vec<usize>,
    /// CPUs the camera reader may run on (empty: any); keep it away from the IMU.
    pub camera_cpus: Vec<usize>,
    /// Hold `/dev/cpu_dma_latency` at this many µs while viwod runs (the kernel's PM QoS
    /// request, as `cyclictest` makes): idle CPUs then stay in states they wake from
    /// within it; 0 keeps them polling. An idle CPU's wake-up is what a sample that
    /// arrives on a quiet machine waits for first (measured in BENCHMARKS.md). It costs
    /// power: a laptop's CPUs no longer sleep deeply. Unset (the default): the kernel's
    /// own choice. Needs root (the device is root's).
    pub cpu_dma_latency_us: Option<u32>,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        RealtimeConfig {
            enabled: false,
            mlockall: true,
            imu_priority: 80,
            wheel_priority: 70,
            fusion_priority: 75,
            imu_cpus: Vec::new(),
            wheel_cpus: Vec::new(),
            fusion_cpus: Vec::new(),
            camera_cpus: Vec::new(),
            cpu_dma_latency_us: None,
        }
    }
}

/// Holds a PM QoS CPU latency request; the kernel drops it when this is dropped (the file
/// closed), so keep it for as long as the bound should hold.
#[derive(Debug)]
pub struct CpuLatencyRequest {
    _file: std::fs::File,
    /// The bound requested, µs.
    pub us: u32,
}

/// What one call managed to apply (for the log and the tests).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Applied {
    /// SCHED_FIFO priority now in force.
    pub priority: Option<u8>,
    /// CPU set now in force.
    pub cpus: Option<Vec<usize>>,
    /// One message per setting that could not be applied.
    pub warnings: Vec<String>,
}

impl RealtimeConfig {
    /// Problems with the values themselves (`key`, message), for config validation.
    pub fn problems(&self) -> Vec<ConfigProblem> {
        let mut out = Vec::new();
        for (key, p) in [
            ("realtime.imu_priority", self.imu_priority),
            ("realtime.wheel_priority", self.wheel_priority),
            ("realtime.fusion_priority", self.fusion_priority),
        ] {
            if p > 99 {
                out.push(ConfigProblem::new(
                    key.to_string(),
                    format!("{p} is not a SCHED_FIFO priority (1–99, 0 = not realtime)"),
                ));
            }
        }
        let ncpu = std::thread::available_parallelism().map_or(usize::MAX, |n| n.get());
        let max = (libc::CPU_SETSIZE as usize).min(1024);
        for (key, cpus) in [
            ("realtime.imu_cpus", &self.imu_cpus),
            ("realtime.wheel_cpus", &self.wheel_cpus),
            ("realtime.fusion_cpus", &self.fusion_cpus),
            ("realtime.camera_cpus", &self.camera_cpus),
        ] {
            if let Some(c) = cpus.iter().find(|&&c| c >= max) {
                out.push(ConfigProblem::new(
                    key.to_string(),
                    format!("CPU {c} is beyond CPU_SETSIZE"),
                ));
            } else if self.enabled
                && let Some(c) = cpus.iter().find(|&&c| c >= ncpu)
            {
                // Not an error: the config may be shared between machines; the
                // affinity call then reports it as a warning.
                tracing::warn!(key, cpu = c, cpus = ncpu, "CPU not present on this machine");
            }
        }
        out
    }

    fn for_thread(&self, thread: &str) -> (u8, &[usize]) {
        match thread {
            "imu" => (self.imu_priority, &self.imu_cpus),
            "wheel" => (self.wheel_priority, &self.wheel_cpus),
            "fusion" => (self.fusion_priority, &self.fusion_cpus),
            "camera" => (0, &self.camera_cpus),
            _ => (0, &[]),
        }
    }

    /// Applies the priority and affinity configured for `thread` to the calling thread.
    /// Logs what was applied and a warning per setting that was not permitted.
    pub fn apply_to_current_thread(&self, thread: &str) -> Applied {
        let mut a = Applied::default();
        if !self.enabled {
            return a;
        }
        let (prio, cpus) = self.for_thread(thread);
        if !cpus.is_empty() {
            match set_affinity(cpus) {
                Ok(()) => a.cpus = Some(cpus.to_vec()),
                Err(e) => a.warnings.push(format!(
                    "realtime: CPU affinity {cpus:?} for thread {thread} not applied: {e}"
                )),
            }
        }
        if prio > 0 {
            match set_fifo(prio) {
                Ok(()) => a.priority = Some(prio),
                Err(e) => a.warnings.push(format!(
                    "realtime: SCHED_FIFO priority {prio} for thread {thread} not permitted \
                     ({e}); the thread runs SCHED_OTHER. Grant it with LimitRTPRIO={prio} \
                     (or AmbientCapabilities=CAP_SYS_NICE) in the unit, or \
                     `@viwo - rtprio {prio}` in /etc/security/limits.d"
                )),
            }
        }
        for w in &a.warnings {
            tracing::warn!("{w}");
        }
        if a.priority.is_some() || a.cpus.is_some() {
            tracing::info!(thread, priority = ?a.priority, cpus = ?a.cpus, "realtime settings applied");
        }
        a
    }

    /// The CPU wake-up latency request (`cpu_dma_latency_us`) when enabled and set: `Ok`
    /// with the request to hold, `Err` with the warning (logged) when the device cannot
    /// be written; `Ok(None)` when not asked for.
    pub fn request_cpu_latency(&self) -> Result<Option<CpuLatencyRequest>, String> {
        const DEV: &str = "/dev/cpu_dma_latency";
        let Some(us) = self.cpu_dma_latency_us.filter(|_| self.enabled) else {
            return Ok(None);
        };
        let value = i32::try_from(us).unwrap_or(i32::MAX);
        let open = || -> std::io::Result<std::fs::File> {
            use std::io::Write;
            let mut f = std::fs::OpenOptions::new().write(true).open(DEV)?;
            // The device takes the bound as a binary s32.
            f.write_all(&value.to_ne_bytes())?;
            Ok(f)
        };
        match open() {
            Ok(f) => {
                tracing::info!(
                    us,
                    "realtime: CPU wake-up latency held at ≤ {us} µs ({DEV})"
                );
                Ok(Some(CpuLatencyRequest { _file: f, us }))
            }
            Err(e) => {
                let w = format!(
                    "realtime: cpu_dma_latency_us = {us} not applied: cannot write {DEV} ({e}); \
                     idle CPUs sleep as the kernel chooses"
                );
                tracing::warn!("{w}");
                Err(w)
            }
        }
    }

    /// `mlockall` for the whole process when enabled; a warning when not permitted.
    pub fn lock_memory(&self) -> Option<String> {
        if !self.enabled || !self.mlockall {
            return None;
        }
        // SAFETY: mlockall takes flags only and has no memory-safety preconditions.
        let r = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if r == 0 {
            tracing::info!("realtime: all current and future memory locked (mlockall)");
            None
        } else {
            let e = std::io::Error::last_os_error();
            let w = format!(
                "realtime: mlockall not permitted ({e}); pages may be swapped out. Grant it \
                 with LimitMEMLOCK=infinity (or AmbientCapabilities=CAP_IPC_LOCK) in the unit"
            );
            tracing::warn!("{w}");
            Some(w)
        }
    }
}

fn set_fifo(priority: u8) -> std::io::Result<()> {
    // SAFETY: sched_param is plain data (musl's has more fields than glibc's).
    let mut param: libc::sched_param = unsafe { std::mem::zeroed() };
    param.sched_priority = i32::from(priority);
    // SAFETY: `param` is a live sched_param; pthread_self() is the calling thread.
    let r = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::from_raw_os_error(r))
    }
}

fn set_affinity(cpus: &[usize]) -> std::io::Result<()> {
    // SAFETY: cpu_set_t is plain data; all-zero is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for &c in cpus {
        // SAFETY: `c` < CPU_SETSIZE is checked by `problems`; CPU_SET bounds-checks too.
        unsafe { libc::CPU_SET(c, &mut set) };
    }
    // SAFETY: pid 0 is the calling thread; `set` is a live cpu_set_t of the given size.
    let r = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The calling thread's scheduling policy and priority (for the tests and `viwo status`).
pub fn current_policy() -> (i32, i32) {
    let mut policy = 0;
    // SAFETY: as in `set_fifo`.
    let mut param: libc::sched_param = unsafe { std::mem::zeroed() };
    // SAFETY: both out-pointers are live locals.
    let r = unsafe { libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param) };
    if r == 0 {
        (policy, param.sched_priority)
    } else {
        (-1, -1)
    }
}

/// The calling thread's allowed CPUs.
pub fn current_cpus() -> Vec<usize> {
    // SAFETY: as in `set_affinity`.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: pid 0 is the calling thread; `set` is a live cpu_set_t of the given size.
    let r = unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
    if r != 0 {
        return Vec::new();
    }
    (0..libc::CPU_SETSIZE as usize)
        // SAFETY: `c` < CPU_SETSIZE.
        .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cpu_latency_bound_is_held_while_its_request_lives_or_warns() {
        // Not asked for, or not enabled: nothing.
        assert!(matches!(
            RealtimeConfig::default().request_cpu_latency(),
            Ok(None)
        ));
        let off = RealtimeConfig {
            cpu_dma_latency_us: Some(0),
            ..RealtimeConfig::default()
        };
        assert!(matches!(off.request_cpu_latency(), Ok(None)));
        let cfg = RealtimeConfig {
            enabled: true,
            ..off
        };
        let read = || -> Option<i32> {
            use std::io::Read;
            let mut b = [0u8; 4];
            std::fs::File::open("/dev/cpu_dma_latency")
                .and_then(|mut f| f.read_exact(&mut b))
                .ok()
                .map(|()| i32::from_ne_bytes(b))
        };
        match cfg.request_cpu_latency() {
            Ok(Some(r)) => {
                assert_eq!(r.us, 0);
                // the kernel's bound is the smallest request: ours
                assert_eq!(read(), Some(0));
            }
            Ok(None) => panic!("enabled and set, but nothing requested"),
            Err(w) => assert!(
                w.contains("cpu_dma_latency_us = 0") && w.contains("/dev/cpu_dma_latency"),
                "{w}"
            ),
        }
    }

    #[test]
    fn disabled_changes_nothing() {
        let before = (current_policy(), current_cpus());
        let a = RealtimeConfig::default().apply_to_current_thread("imu");
        assert_eq!(a, Applied::default());
        assert_eq!((current_policy(), current_cpus()), before);
    }

    #[test]
    fn affinity_is_applied_and_fifo_either_applies_or_warns() {
        std::thread::spawn(|| {
            let cfg = RealtimeConfig {
                enabled: true,
                imu_priority: 10,
                imu_cpus: vec![0],
                ..Default::default()
            };
            let a = cfg.apply_to_current_thread("imu");
            assert_eq!(a.cpus, Some(vec![0]), "{a:?}");
            assert_eq!(current_cpus(), vec![0]);
            let (policy, prio) = current_policy();
            match a.priority {
                Some(p) => assert_eq!((policy, prio), (libc::SCHED_FIFO, i32::from(p))),
                None => {
                    assert_eq!(policy, libc::SCHED_OTHER);
                    assert_eq!(a.warnings.len(), 1, "{a:?}");
                    assert!(a.warnings[0].contains("SCHED_FIFO priority 10 for thread imu"));
                    assert!(a.warnings[0].contains("LimitRTPRIO"));
                }
            }
        })
        .join()
        .map_err(|_| "thread panicked")
        .unwrap_or_else(|e| panic!("{e}"));
    }

    #[test]
    fn impossible_cpu_is_a_warning_not_a_failure() {
        std::thread::spawn(|| {
            let ncpu = std::thread::available_parallelism().map_or(1, |n| n.get());
            let cfg = RealtimeConfig {
                enabled: true,
                fusion_priority: 0,
                fusion_cpus: vec![ncpu + 3],
                ..Default::default()
            };
            let before = current_cpus();
            let a = cfg.apply_to_current_thread("fusion");
            assert_eq!(a.cpus, None);
            assert_eq!(a.warnings.len(), 1, "{a:?}");
            assert!(a.warnings[0].contains("CPU affinity"), "{a:?}");
            assert_eq!(current_cpus(), before);
        })
        .join()
        .map_err(|_| "thread panicked")
        .unwrap_or_else(|e| panic!("{e}"));
    }

    #[test]
    fn out_of_range_values_are_config_problems() {
        let cfg = RealtimeConfig {
            imu_priority: 120,
            camera_cpus: vec![100_000],
            ..Default::default()
        };
        let p = cfg.problems();
        let keys: Vec<_> = p.iter().map(|p| p.key.as_str()).collect();
        assert_eq!(keys, vec!["realtime.imu_priority", "realtime.camera_cpus"]);
    }
}
