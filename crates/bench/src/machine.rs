//! The machine a benchmark ran on: every table starts with these facts, because figures from a
//! noisy 2-core box only mean something beside the cores, the CPU, the build and the threads.

use nimbus_core::{Error, Result};

/// Facts about the machine and the build, printed above every benchmark table.
#[derive(Debug, Clone, PartialEq)]
pub struct Machine {
    /// Logical cores the OS offers this process.
    pub cores: usize,
    /// `model name` from /proc/cpuinfo, or "unknown".
    pub cpu_model: String,
    /// "release" or "debug" (from `cfg!(debug_assertions)` of this crate's build).
    pub profile: &'static str,
    /// Threads in the rayon pool the benchmark runs in.
    pub threads: usize,
    /// SIMD level the code was compiled for (the default x86-64 target is SSE2 only).
    pub simd: &'static str,
    /// 1-minute load average when the run started (from /proc/loadavg): on a shared machine a
    /// load above the core count inflates every wall-clock figure.
    pub load: Option<f64>,
    /// How fast the host was when the run started ([`HostProbe`]): on a shared VM the same code
    /// runs up to 1.6× slower in some minutes, so figures from different runs compare only
    /// beside it.
    pub probe: HostProbe,
}

/// A fixed workload timed on one thread before a benchmark: a dependent floating-point chain
/// (its time per step follows the core's clock) and a read of a buffer larger than the caches
/// (its rate follows the memory bandwidth the host grants). Higher ns or lower GB/s than in
/// another run means a slower host minute, not slower code.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HostProbe {
    /// Nanoseconds per step of the dependent chain (best of 3).
    pub chain_ns: f64,
    /// Read bandwidth over a 64 MiB buffer in GB/s (best of 3).
    pub read_gbs: f64,
}

impl HostProbe {
    /// Steps of the chain and bytes of the buffer: ≈ 5 ms each on this project's machine.
    const STEPS: u32 = 1 << 22;
    const BYTES: usize = 64 << 20;

    pub fn measure() -> HostProbe {
        use std::hint::black_box;
        use std::time::Instant;
        let mut chain_ns = f64::INFINITY;
        for _ in 0..3 {
            let t = Instant::now();
            let (mut x, a, b) = (black_box(1.0f64), black_box(0.999_999_9f64), black_box(1e-7f64));
            for _ in 0..Self::STEPS {
                x = x * a + b;
            }
            black_box(x);
            chain_ns = chain_ns.min(t.elapsed().as_secs_f64() * 1e9 / Self::STEPS as f64);
        }
        // Touched once before timing, so the reads do not time page faults.
        let buf: Vec<u64> = (0..Self::BYTES / 8).map(|i| i as u64).collect();
        let mut read_gbs = 0.0f64;
        for _ in 0..3 {
            let t = Instant::now();
            let sum = black_box(&buf).iter().fold(0u64, |a, &v| a.wrapping_add(v));
            black_box(sum);
            read_gbs = read_gbs.max(Self::BYTES as f64 / t.elapsed().as_secs_f64().max(1e-9) / 1e9);
        }
        HostProbe { chain_ns, read_gbs }
    }
}

impl Machine {
    /// Detect the facts of the current process (call inside the thread pool that will run).
    pub fn detect() -> Machine {
        let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
        let cpu_model = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|s| cpu_model_from(&s))
            .unwrap_or_else(|| "unknown".to_string());
        let load = std::fs::read_to_string("/proc/loadavg").ok().and_then(|s| load_from(&s));
        let probe = HostProbe::measure();
        Machine {
            cores,
            cpu_model,
            profile: build_profile(),
            threads: rayon::current_num_threads(),
            simd: simd_level(),
            load,
            probe,
        }
    }

    /// One line for the top of a table.
    pub fn summary(&self) -> String {
        let load = self.load.map_or(String::new(), |l| format!(" | load average: {l:.2}"));
        format!(
            "machine: {} cores, {} | build: {} ({}) | threads: {}{load} | host probe: {:.2} ns/chain step, {:.1} GB/s read",
            self.cores,
            self.cpu_model,
            self.profile,
            self.simd,
            self.threads,
            self.probe.chain_ns,
            self.probe.read_gbs
        )
    }

    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "cores": self.cores,
            "cpu_model": self.cpu_model,
            "profile": self.profile,
            "simd": self.simd,
            "threads": self.threads,
            "load_average_1min": self.load,
            "probe_chain_ns": self.probe.chain_ns,
            "probe_read_gbs": self.probe.read_gbs,
        })
    }
}

/// The first `model name` line of a /proc/cpuinfo text.
pub fn cpu_model_from(cpuinfo: &str) -> Option<String> {
    cpuinfo
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, v)| v.trim().to_string())
        .filter(|v| !v.is_empty())
}

/// The 1-minute load average, the first field of /proc/loadavg.
pub fn load_from(loadavg: &str) -> Option<f64> {
    loadavg.split_whitespace().next()?.parse::<f64>().ok().filter(|l| l.is_finite() && *l >= 0.0)
}

pub fn build_profile() -> &'static str {
    if cfg!(debug_assertions) {
        "debug"
    } else {
        "release"
    }
}

fn simd_level() -> &'static str {
    if cfg!(target_feature = "avx512f") {
        "avx512"
    } else if cfg!(target_feature = "avx2") {
        "avx2"
    } else if cfg!(target_feature = "sse4.1") {
        "sse4.1"
    } else if cfg!(target_arch = "x86_64") {
        "sse2"
    } else {
        std::env::consts::ARCH
    }
}

/// Refuse to benchmark a debug build (its figures are 10–100× off) unless asked to.
pub fn require_release(allow_debug: bool) -> Result<()> {
    check_profile(build_profile(), allow_debug)
}

fn check_profile(profile: &str, allow_debug: bool) -> Result<()> {
    if profile == "debug" && !allow_debug {
        return Err(Error::new("refusing to benchmark a debug build: its timings are meaningless")
            .with_help(
                "build with `cargo build --release` and run target/release/nimbus, or pass --allow-debug",
            ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_model_is_read_from_cpuinfo() {
        let text = "processor\t: 0\nvendor_id\t: GenuineIntel\nmodel name\t: Intel(R) Xeon(R) Processor\n";
        assert_eq!(cpu_model_from(text).as_deref(), Some("Intel(R) Xeon(R) Processor"));
        assert_eq!(cpu_model_from("processor : 0\n"), None);
        assert_eq!(cpu_model_from("model name :   \n"), None);
        assert_eq!(load_from("12.43 13.22 13.21 13/235 18545\n"), Some(12.43));
        assert_eq!(load_from(""), None);
    }

    #[test]
    fn debug_builds_are_refused_unless_allowed() {
        assert!(check_profile("debug", false).unwrap_err().help.unwrap().contains("--allow-debug"));
        assert!(check_profile("debug", true).is_ok());
        assert!(check_profile("release", false).is_ok());
        let m = Machine::detect();
        assert!(m.cores >= 1 && m.threads >= 1);
        assert!(m.summary().contains("threads") && m.summary().contains("host probe"));
        // A chain step is a multiply and an add (a few ns at most on any host this runs on),
        // and memory reads at least 0.1 GB/s.
        let p = m.probe;
        assert!(p.chain_ns > 0.05 && p.chain_ns < 1000.0, "{p:?}");
        assert!(p.read_gbs > 0.1 && p.read_gbs.is_finite(), "{p:?}");
    }
}
