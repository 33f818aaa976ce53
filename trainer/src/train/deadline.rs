//! The batch job's end time. A run inside a Slurm job stops for requeue (a checkpoint, exit
//! code 75) before the job's time limit even when no warning signal comes: Slurm sets
//! `SLURM_JOB_END_TIME` (Unix seconds) where it knows it; older versions (22.05 among them) do
//! not, and then `squeue -h -j $SLURM_JOB_ID -o %e` tells it, asked with `TZ=UTC` so that the
//! local time it prints is UTC.
//!
//! The run stops once the time left is below [`margin`]: a floor for the batch system's own
//! slack, three times the slowest checkpoint read or write this process has measured, and the
//! longest turn of the loop measured (a turn is finished before the checkpoint is written).

use std::time::{Duration, SystemTime};

/// Time kept before the job's end on top of the measured figures. Slurm delivers a
/// `--signal=...@S` warning up to 60 s early, and at the time limit it sends SIGTERM and then
/// SIGKILL after its `KillWait` (30 s by default).
pub const MARGIN_FLOOR: Duration = Duration::from_secs(60);

/// How long before the end a run stops: [`MARGIN_FLOOR`] + 3 x `checkpoint` + `turn`.
pub fn margin(checkpoint: Duration, turn: Duration) -> Duration {
    MARGIN_FLOOR + 3 * checkpoint + turn
}

/// The end of the batch job this process runs in.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Deadline {
    /// Unix seconds.
    pub end_unix_s: u64,
    /// Where it was learnt (`SLURM_JOB_END_TIME` or `squeue`).
    pub source: &'static str,
}

impl Deadline {
    /// The deadline of the Slurm job this process runs in, if any (none outside a job, or for
    /// a job without a time limit).
    pub fn from_environment() -> Option<Self> {
        let end = std::env::var("SLURM_JOB_END_TIME").ok();
        let job = std::env::var("SLURM_JOB_ID").ok();
        Self::learn(end.as_deref(), job.as_deref(), squeue_end_time)
    }

    /// The deadline from `SLURM_JOB_END_TIME`'s value `end`, else from `squeue(job)`'s
    /// output for the job id `job`.
    pub fn learn(
        end: Option<&str>,
        job: Option<&str>,
        squeue: impl FnOnce(&str) -> Option<String>,
    ) -> Option<Self> {
        if let Some(end) = end.map(str::trim).filter(|e| !e.is_empty()) {
            return match end.parse::<u64>() {
                Ok(s) if s > 0 => Some(Self {
                    end_unix_s: s,
                    source: "SLURM_JOB_END_TIME",
                }),
                _ => {
                    tracing::warn!("SLURM_JOB_END_TIME={end} is no Unix time; ignored");
                    None
                }
            };
        }
        let job = job.map(str::trim).filter(|j| !j.is_empty())?;
        let text = squeue(job)?;
        match parse_utc(text.trim()) {
            Some(s) => Some(Self {
                end_unix_s: s,
                source: "squeue",
            }),
            None => {
                tracing::debug!("squeue gives no end time for job {job}: {text:?}");
                None
            }
        }
    }

    /// Time left at `now` (zero once past).
    pub fn remaining(&self, now: SystemTime) -> Duration {
        let end = SystemTime::UNIX_EPOCH + Duration::from_secs(self.end_unix_s);
        end.duration_since(now).unwrap_or(Duration::ZERO)
    }
}

/// `squeue -h -j JOB -o %e` with `TZ=UTC`; `None` (with a warning) when it cannot run.
fn squeue_end_time(job: &str) -> Option<String> {
    let out = std::process::Command::new("squeue")
        .args(["-h", "-j", job, "-o", "%e"])
        .env("TZ", "UTC")
        .output();
    match out {
        Ok(o) if o.status.success() => Some(String::from_utf8_lossy(&o.stdout).into_owned()),
        Ok(o) => {
            tracing::warn!(
                "squeue -j {job}: {}; the run does not know the job's end time",
                String::from_utf8_lossy(&o.stderr).trim()
            );
            None
        }
        Err(e) => {
            tracing::warn!("running squeue: {e}; the run does not know the job's end time");
            None
        }
    }
}

/// `YYYY-MM-DDTHH:MM:SS` read as UTC, in Unix seconds; `None` for anything else (Slurm's
/// `Unknown`, `N/A`, `NONE`).
pub fn parse_utc(text: &str) -> Option<u64> {
    let (date, time) = text.split_once('T')?;
    let num = |s: &str| s.parse::<i64>().ok();
    let d: Vec<i64> = date.split('-').map(num).collect::<Option<_>>()?;
    let t: Vec<i64> = time.split(':').map(num).collect::<Option<_>>()?;
    let ([y, m, day], [hh, mm, ss]) = (d.as_slice(), t.as_slice()) else {
        return None;
    };
    let ok = (1..=12).contains(m)
        && (1..=31).contains(day)
        && (0..24).contains(hh)
        && (0..60).contains(mm)
        && (0..=60).contains(ss);
    if !ok {
        return None;
    }
    let secs = days_from_civil(*y, *m, *day) * 86_400 + hh * 3600 + mm * 60 + ss;
    u64::try_from(secs).ok()
}

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's `days_from_civil`).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn squeue_times_read_as_utc() {
        assert_eq!(parse_utc("1970-01-01T00:00:00"), Some(0));
        assert_eq!(parse_utc("2000-03-01T00:00:01"), Some(951_868_801));
        assert_eq!(parse_utc("2026-12-16T09:41:57"), Some(1_797_414_117));
        for bad in [
            "Unknown",
            "N/A",
            "NONE",
            "",
            "2026-13-01T00:00:00",
            "2026-01-01 00:00",
        ] {
            assert_eq!(parse_utc(bad), None, "{bad}");
        }
    }

    #[test]
    fn the_end_time_variable_wins_over_squeue() {
        let never = |_: &str| -> Option<String> { panic!("squeue asked") };
        let d = Deadline::learn(Some("1797414117"), Some("12"), never).unwrap();
        assert_eq!(
            (d.end_unix_s, d.source),
            (1_797_414_117, "SLURM_JOB_END_TIME")
        );
        assert_eq!(Deadline::learn(Some("soon"), Some("12"), never), None);
        assert_eq!(Deadline::learn(None, None, never), None, "not in a job");
        let asked = |job: &str| {
            assert_eq!(job, "12");
            Some("2026-12-16T09:41:57\n".to_string())
        };
        let d = Deadline::learn(None, Some("12"), asked).unwrap();
        assert_eq!((d.end_unix_s, d.source), (1_797_414_117, "squeue"));
        let unlimited = |_: &str| Some("Unknown\n".to_string());
        assert_eq!(Deadline::learn(None, Some("12"), unlimited), None);
        let no_squeue = |_: &str| None;
        assert_eq!(Deadline::learn(None, Some("12"), no_squeue), None);
    }

    #[test]
    fn time_left_and_margin() {
        let d = Deadline {
            end_unix_s: 1000,
            source: "test",
        };
        let at = |s: u64| SystemTime::UNIX_EPOCH + Duration::from_secs(s);
        assert_eq!(d.remaining(at(940)), Duration::from_secs(60));
        assert_eq!(d.remaining(at(2000)), Duration::ZERO);
        let m = margin(Duration::from_secs(2), Duration::from_millis(500));
        assert_eq!(m, Duration::from_millis(66_500));
    }
}
