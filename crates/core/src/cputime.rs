//! CPU time of the whole process, for benchmarks on a shared machine: unlike wall time it does
//! not count time the threads spent waiting for a core.

/// Seconds of CPU used by every thread of this process so far, including threads that have
/// exited (`CLOCK_PROCESS_CPUTIME_ID`, nanosecond resolution), so differences never go negative.
/// `None` off Linux.
pub fn process_cpu_seconds() -> Option<f64> {
    #[cfg(all(target_os = "linux", target_pointer_width = "64"))]
    {
        #[repr(C)]
        struct Timespec {
            sec: i64,
            nsec: i64,
        }
        extern "C" {
            fn clock_gettime(clock: i32, tp: *mut Timespec) -> i32;
        }
        const CLOCK_PROCESS_CPUTIME_ID: i32 = 2;
        let mut t = Timespec { sec: 0, nsec: 0 };
        // SAFETY: a valid pointer to a struct with the layout of the 64-bit Linux timespec.
        if unsafe { clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &mut t) } == 0 {
            return Some(t.sec as f64 + t.nsec as f64 * 1e-9);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::{Duration, Instant};

    #[test]
    fn counts_busy_work_and_never_goes_back() {
        let Some(c0) = process_cpu_seconds() else { return };
        let t = Instant::now();
        let mut x = 0u64;
        while t.elapsed() < Duration::from_millis(20) {
            x = std::hint::black_box(x.wrapping_mul(31).wrapping_add(7));
        }
        std::hint::black_box(x);
        // A thread that ran and exited still counts.
        std::thread::spawn(|| {
            let t = Instant::now();
            while t.elapsed() < Duration::from_millis(5) {
                std::hint::black_box(0);
            }
        })
        .join()
        .unwrap();
        let c1 = process_cpu_seconds().unwrap();
        assert!(c1 > c0, "CPU time went from {c0} to {c1}");
    }
}
