//! What a job asks a batch scheduler for: memory, CPUs and a time limit, either as its spec
//! states them (`"resources"`) or from an estimate of its size. The estimate is a model of
//! runs measured on two cores (README, "At the paper's scale"), made generous on purpose: a
//! Slurm job that asks too little is killed near its end, one that asks too much only waits
//! longer in the queue.

use serde::{Deserialize, Serialize};

/// Bytes a particle of one kept snapshot takes in memory (positions and velocities in f64,
/// the ID in u64).
pub const BYTES_PER_PARTICLE: u64 = 56;
/// Snapshots kept whole at once when no further halo selection needs every snapshot whole:
/// the analysis keeps of each only the selected haloes' members once it has served.
pub const SNAPSHOTS_KEPT: u64 = 3;
/// Memory beside the particles: the program, the IC field's half spectrum, the grids.
pub const BASE_MEMORY: u64 = 1 << 30;
/// The time every job is given beside its estimate (the scheduler's start-up, a slow
/// filesystem), seconds.
pub const BASE_SECONDS: f64 = 600.0;
/// The factor between the measured model and the time asked for.
pub const TIME_SAFETY: f64 = 2.0;
/// The smallest memory limit a job can run under.
pub const MIN_MEMORY: u64 = 64 << 20;
/// The most CPUs a spec may ask for.
pub const MAX_CPUS: u32 = 4096;
/// The longest time limit a spec may ask for: a year, in seconds.
pub const MAX_SECONDS: u64 = 365 * 86_400;

/// The paper's run, the model's unit: 256³ particles …
const PAPER_PARTICLES: f64 = 16_777_216.0;
/// … with this many FoF groups of 10 particles or more.
const PAPER_GROUPS: f64 = 13_021.0;
/// Seconds a particle costs on two cores in every stage but the top-hat (reading, hashing,
/// FoF, unbinding, proto-haloes, the IC field): 29 s at 256³ and 239 s at 512³.
const SECONDS_PER_PARTICLE: f64 = 1.8e-6;
/// Seconds of the top-hat stage for the paper's run on two cores (`"auto"` or `"grid"`); it
/// grows as the haloes and, at fixed haloes, as N^(1/3) (11 s at 256³, 163 s at 512³ with
/// eight times the haloes).
const PAPER_TOPHAT_SECONDS: f64 = 11.0;
/// How much longer the exact top-hat sums take than the grid (209 s against 10 s at 256³).
const EXACT_TOPHAT_FACTOR: f64 = 20.0;

/// A job's resources as its spec states them; each unset one comes from the estimate (or the
/// server's setting).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ResourceSpec {
    /// Memory, as Slurm and `--job-memory` write it: `24GiB`, `512M`, bytes.
    pub memory: Option<String>,
    /// CPUs (`--cpus-per-task`), also the analysis' threads.
    pub cpus: Option<u32>,
    /// The time limit, as Slurm writes it: `MM`, `MM:SS`, `HH:MM:SS`, `D-HH`, `D-HH:MM` or
    /// `D-HH:MM:SS`.
    pub time: Option<String>,
}

impl ResourceSpec {
    /// The memory in bytes, when stated.
    ///
    /// # Errors
    /// A size that does not parse, or under [`MIN_MEMORY`].
    pub fn memory_bytes(&self) -> Result<Option<u64>, String> {
        self.memory.as_deref().map(parse_memory).transpose()
    }

    /// The time limit in seconds, when stated.
    ///
    /// # Errors
    /// A time that does not parse, zero, or over [`MAX_SECONDS`].
    pub fn time_seconds(&self) -> Result<Option<u64>, String> {
        self.time.as_deref().map(parse_time).transpose()
    }

    /// Checks every stated value.
    ///
    /// # Errors
    /// The field and what is wrong with it.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        self.memory_bytes().map_err(|e| ("memory", e))?;
        self.time_seconds().map_err(|e| ("time", e))?;
        if let Some(cpus) = self.cpus
            && !(1..=MAX_CPUS).contains(&cpus)
        {
            return Err(("cpus", format!("{cpus} is not in 1 … {MAX_CPUS}")));
        }
        Ok(())
    }
}

/// A size in bytes: a number of bytes, or a number with `K`, `M`, `G`, `T` (powers of 1024,
/// with or without `iB` or `B`).
///
/// # Errors
/// Anything else, and sizes under [`MIN_MEMORY`] (too small to start the analysis at all).
pub fn parse_memory(text: &str) -> Result<u64, String> {
    let t = text.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (number, unit) = t.split_at(split);
    let number: f64 = number
        .parse()
        .map_err(|_| format!("{text:?} is not a size such as 24GiB, 512M or 6g"))?;
    let scale: u64 = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1,
        "k" | "kib" | "kb" => 1 << 10,
        "m" | "mib" | "mb" => 1 << 20,
        "g" | "gib" | "gb" => 1 << 30,
        "t" | "tib" | "tb" => 1 << 40,
        _ => return Err(format!("{text:?}: unknown unit {unit:?} (K, M, G, T)")),
    };
    let bytes = number * scale as f64;
    if !(bytes.is_finite() && bytes >= MIN_MEMORY as f64 && bytes < 2f64.powi(62)) {
        return Err(format!("{text:?}: a job's memory is at least 64 MiB"));
    }
    Ok(bytes as u64)
}

/// A time limit in seconds, from Slurm's forms: `MM`, `MM:SS`, `HH:MM:SS`, `D-HH`,
/// `D-HH:MM`, `D-HH:MM:SS`.
///
/// # Errors
/// Anything else, a field out of range (minutes and seconds under 60, hours under 24 after a
/// day count), zero, or more than [`MAX_SECONDS`].
pub fn parse_time(text: &str) -> Result<u64, String> {
    let bad = || {
        format!(
            "{text:?} is not a time limit such as 90 (minutes), 12:00:00 or 2-00:00:00 \
             (days-hours:minutes:seconds)"
        )
    };
    let number = |s: &str| -> Result<u64, String> {
        if s.is_empty() || s.len() > 9 || !s.bytes().all(|b| b.is_ascii_digit()) {
            return Err(bad());
        }
        s.parse().map_err(|_| bad())
    };
    let t = text.trim();
    let (days, clock) = match t.split_once('-') {
        Some((d, rest)) => (Some(number(d)?), rest),
        None => (None, t),
    };
    let fields = clock
        .split(':')
        .map(number)
        .collect::<Result<Vec<u64>, _>>()?;
    let in_range = |v: u64, limit: u64| if v < limit { Ok(v) } else { Err(bad()) };
    let seconds = match (days, fields.as_slice()) {
        (None, [m]) => m * 60,
        (None, [m, s]) => m * 60 + in_range(*s, 60)?,
        (None, [h, m, s]) => h * 3600 + in_range(*m, 60)? * 60 + in_range(*s, 60)?,
        (Some(d), [h]) => d * 86_400 + in_range(*h, 24)? * 3600,
        (Some(d), [h, m]) => d * 86_400 + in_range(*h, 24)? * 3600 + in_range(*m, 60)? * 60,
        (Some(d), [h, m, s]) => {
            d * 86_400 + in_range(*h, 24)? * 3600 + in_range(*m, 60)? * 60 + in_range(*s, 60)?
        }
        _ => return Err(bad()),
    };
    if seconds == 0 {
        return Err(format!("{text:?}: a time limit is longer than zero"));
    }
    if seconds > MAX_SECONDS {
        return Err(format!("{text:?}: a time limit is at most a year"));
    }
    Ok(seconds)
}

/// `D-HH:MM:SS`, as Slurm's `--time` takes it.
pub fn format_time(seconds: u64) -> String {
    let (d, rest) = (seconds / 86_400, seconds % 86_400);
    format!(
        "{d}-{:02}:{:02}:{:02}",
        rest / 3600,
        rest % 3600 / 60,
        rest % 60
    )
}

/// What the estimate knows of a job before it runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobSize {
    /// Particles of the analysed type in the largest of the job's snapshots.
    pub particles: u64,
    /// Snapshots the job reads.
    pub snapshots: u64,
    /// Whether every snapshot is kept whole (further halo selections at other snapshots).
    pub whole_snapshots: bool,
    /// Groups of the job's halo catalogue; `None` for friends-of-friends, whose groups are
    /// not known before it runs (the paper's density of groups is assumed).
    pub groups: Option<u64>,
    /// Whether the top-hat stage evaluates exact sums for every halo.
    pub exact_tophat: bool,
}

/// What a job asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Request {
    /// Memory, bytes.
    pub memory_bytes: u64,
    /// CPUs, and the analysis' threads.
    pub cpus: u32,
    /// Time limit, seconds.
    pub time_seconds: u64,
}

/// The memory a job of this size needs, bytes: [`SNAPSHOTS_KEPT`] snapshots (every one when
/// they are kept whole) of [`BYTES_PER_PARTICLE`], and [`BASE_MEMORY`]. The paper's run
/// (256³, six snapshots) measured 2.2 GB against 3.9 GB estimated; 512³ 17.6 GB against 23.6.
pub fn estimate_memory(size: &JobSize) -> u64 {
    let kept = if size.whole_snapshots {
        size.snapshots
    } else {
        size.snapshots.min(SNAPSHOTS_KEPT)
    }
    .max(1);
    size.particles
        .saturating_mul(BYTES_PER_PARTICLE)
        .saturating_mul(kept)
        .saturating_add(BASE_MEMORY)
}

/// The time limit a job of this size on `cpus` CPUs needs, seconds: the measured two-core
/// model (every stage as the particles, the top-hat as the haloes times N^(1/3)), times
/// [`TIME_SAFETY`], plus [`BASE_SECONDS`]; one CPU doubles it, more than two are not counted
/// on; in whole minutes, as Slurm counts. The paper's run measured 40 s against 12 min
/// asked for; 512³ 6 min 42 s against 24 min.
pub fn estimate_seconds(size: &JobSize, cpus: u32) -> u64 {
    let n = size.particles as f64;
    let groups = size
        .groups
        .map_or(n / PAPER_PARTICLES * PAPER_GROUPS, |g| g as f64);
    let mut tophat = PAPER_TOPHAT_SECONDS * (groups / PAPER_GROUPS) * (n / PAPER_PARTICLES).cbrt();
    if size.exact_tophat {
        tophat *= EXACT_TOPHAT_FACTOR;
    }
    let two_cores = SECONDS_PER_PARTICLE * n + tophat;
    let slowdown = 2.0 / f64::from(cpus.clamp(1, 2));
    let seconds = BASE_SECONDS + TIME_SAFETY * two_cores * slowdown;
    whole_minutes((seconds.ceil() as u64).min(MAX_SECONDS))
}

/// `seconds` rounded up to whole minutes, Slurm's unit of a time limit.
fn whole_minutes(seconds: u64) -> u64 {
    seconds.div_ceil(60).max(1) * 60
}

/// What a job asks for: each resource its spec states, else `default_memory` and
/// `default_cpus` (the server's settings) when given, else the estimate. The time limit is
/// in whole minutes (a stated `10:30` asks for 11).
///
/// # Errors
/// A stated value that does not parse (a validated spec has none).
pub fn request(
    stated: Option<&ResourceSpec>,
    size: &JobSize,
    default_memory: Option<u64>,
    default_cpus: u32,
) -> Result<Request, String> {
    let stated = stated.cloned().unwrap_or_default();
    let cpus = stated.cpus.unwrap_or(default_cpus).max(1);
    let memory_bytes = match stated.memory_bytes()? {
        Some(m) => m,
        None => default_memory.unwrap_or_else(|| estimate_memory(size)),
    };
    let time_seconds = match stated.time_seconds()? {
        Some(t) => whole_minutes(t),
        None => estimate_seconds(size, cpus),
    };
    Ok(Request {
        memory_bytes,
        cpus,
        time_seconds,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_run() -> JobSize {
        JobSize {
            particles: 256 * 256 * 256,
            snapshots: 6,
            whole_snapshots: false,
            groups: None,
            exact_tophat: false,
        }
    }

    #[test]
    fn sizes_parse_as_slurm_and_job_memory_write_them() {
        assert_eq!(parse_memory("6GiB"), Ok(6 << 30));
        assert_eq!(parse_memory("512M"), Ok(512 << 20));
        assert_eq!(parse_memory("1.5g"), Ok(3 << 29));
        assert_eq!(parse_memory(" 2T "), Ok(2 << 40));
        assert_eq!(parse_memory("134217728"), Ok(128 << 20));
        for bad in [
            "1M",
            "lots",
            "6 parsecs",
            "",
            "G",
            "1e9",
            "-4G",
            "99999999999T",
        ] {
            assert!(parse_memory(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn time_limits_parse_in_every_form_slurm_takes() {
        assert_eq!(parse_time("90"), Ok(5400));
        assert_eq!(parse_time("10:30"), Ok(630));
        assert_eq!(parse_time("12:00:00"), Ok(43_200));
        assert_eq!(parse_time("2-0"), Ok(172_800));
        assert_eq!(parse_time("1-02:03"), Ok(93_780));
        assert_eq!(parse_time("1-02:03:04"), Ok(93_784));
        assert_eq!(parse_time("100:00:00"), Ok(360_000));
        for bad in [
            "",
            "0",
            "0:00",
            "1:60",
            "1:2:3:4",
            "1-24",
            "a",
            "-5",
            "1-",
            "5-1:2:3:4",
            "1.5",
            "366-00",
            "99999999999",
        ] {
            assert!(parse_time(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn a_formatted_time_parses_back_to_itself() {
        for s in [60, 61, 3599, 3600, 86_399, 86_400, 93_784, MAX_SECONDS] {
            assert_eq!(parse_time(&format_time(s)), Ok(s), "{}", format_time(s));
        }
        assert_eq!(format_time(93_784), "1-02:03:04");
    }

    #[test]
    fn the_estimate_covers_the_measured_runs() {
        // 256³ six snapshots: 2.2 GB peak and 40 s on two cores.
        let paper = paper_run();
        assert!(estimate_memory(&paper) > 2_200_000_000);
        assert!(estimate_seconds(&paper, 2) > 40 * 2);
        // 512³ (the 256³ run tiled): 17.6 GB and 402 s.
        let big = JobSize {
            particles: 512 * 512 * 512,
            ..paper
        };
        assert!(estimate_memory(&big) > 17_600_000_000);
        assert!(estimate_memory(&big) < 2 * 17_600_000_000);
        assert!(estimate_seconds(&big, 2) > 2 * 402);
    }

    #[test]
    fn the_estimate_grows_with_what_the_job_holds_and_does() {
        let paper = paper_run();
        let whole = JobSize {
            whole_snapshots: true,
            ..paper
        };
        assert_eq!(
            estimate_memory(&whole) - BASE_MEMORY,
            2 * (estimate_memory(&paper) - BASE_MEMORY)
        );
        let two = JobSize {
            snapshots: 2,
            ..paper
        };
        assert!(estimate_memory(&two) < estimate_memory(&paper));
        let exact = JobSize {
            exact_tophat: true,
            ..paper
        };
        assert!(estimate_seconds(&exact, 2) > estimate_seconds(&paper, 2));
        let many_groups = JobSize {
            groups: Some(100_000),
            ..paper
        };
        assert!(estimate_seconds(&many_groups, 2) > estimate_seconds(&paper, 2));
        assert!(estimate_seconds(&paper, 1) > estimate_seconds(&paper, 2));
        assert_eq!(estimate_seconds(&paper, 64), estimate_seconds(&paper, 2));
        // Nothing overflows at absurd sizes.
        let absurd = JobSize {
            particles: u64::MAX,
            ..whole
        };
        assert_eq!(estimate_memory(&absurd), u64::MAX);
        assert_eq!(estimate_seconds(&absurd, 1), MAX_SECONDS);
    }

    #[test]
    fn what_the_spec_states_wins_then_the_server_then_the_estimate() {
        let size = paper_run();
        let estimated = request(None, &size, None, 2).unwrap();
        assert_eq!(estimated.memory_bytes, estimate_memory(&size));
        assert_eq!(estimated.time_seconds, estimate_seconds(&size, 2));
        assert_eq!(estimated.cpus, 2);
        assert_eq!(estimated.time_seconds % 60, 0);
        let server = request(None, &size, Some(8 << 30), 4).unwrap();
        assert_eq!((server.memory_bytes, server.cpus), (8 << 30, 4));
        let stated = ResourceSpec {
            memory: Some("24GiB".into()),
            cpus: Some(1),
            time: Some("2-00:00:00".into()),
        };
        let r = request(Some(&stated), &size, Some(8 << 30), 4).unwrap();
        assert_eq!(
            r,
            Request {
                memory_bytes: 24 << 30,
                cpus: 1,
                time_seconds: 172_800
            }
        );
        // Only the time stated: the memory still comes from the server.
        let time_only = ResourceSpec {
            time: Some("30".into()),
            ..ResourceSpec::default()
        };
        let r = request(Some(&time_only), &size, Some(8 << 30), 4).unwrap();
        assert_eq!((r.memory_bytes, r.time_seconds), (8 << 30, 1800));
        // Slurm counts whole minutes.
        let odd = ResourceSpec {
            time: Some("10:30".into()),
            ..ResourceSpec::default()
        };
        assert_eq!(
            request(Some(&odd), &size, None, 2).unwrap().time_seconds,
            660
        );
    }

    #[test]
    fn stated_resources_are_validated_by_field() {
        assert!(ResourceSpec::default().validate().is_ok());
        let bad_cpus = ResourceSpec {
            cpus: Some(0),
            ..ResourceSpec::default()
        };
        assert_eq!(bad_cpus.validate().unwrap_err().0, "cpus");
        let bad_time = ResourceSpec {
            time: Some("soon".into()),
            ..ResourceSpec::default()
        };
        assert_eq!(bad_time.validate().unwrap_err().0, "time");
        let bad_memory = ResourceSpec {
            memory: Some("1K".into()),
            ..ResourceSpec::default()
        };
        assert_eq!(bad_memory.validate().unwrap_err().0, "memory");
    }
}
