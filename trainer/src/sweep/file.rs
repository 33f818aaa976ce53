//! The sweep file (TOML): a base training config, variants (a name and `--set` overrides),
//! seeds, overrides for every run, how each run is executed (worker threads), the final
//! evaluation's protocol, and the resources of a Slurm job array. Unknown fields are rejected;
//! errors name the file and the field.

use crate::error::bad_input;
use crate::evaluation::LightsEval;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A sweep file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepFile {
    /// The training config every run starts from, relative to the sweep file's directory.
    pub base: PathBuf,
    /// `run.seed` of the runs: each variant is trained once per seed.
    pub seeds: Vec<u64>,
    /// `--set` overrides of every run, applied after the base file and before the variant's.
    #[serde(default)]
    pub overrides: Vec<String>,
    /// Worker threads of each run (its `--threads`). They set the speed, not the result: a run
    /// trains the same on any thread count.
    #[serde(default = "default_threads")]
    pub threads: usize,
    /// The sweep directory when `--dir` is not given, relative to the sweep file's directory
    /// (default `runs/sweeps/<file stem>` in the working directory).
    #[serde(default)]
    pub dir: Option<PathBuf>,
    /// The variants, in order (`[[variant]]` tables).
    #[serde(rename = "variant")]
    pub variants: Vec<VariantSpec>,
    #[serde(default)]
    pub eval: FinalEval,
    #[serde(default)]
    pub slurm: SlurmSettings,
}

fn default_threads() -> usize {
    2
}

/// One variant: its name (the first part of its runs' directories) and its `--set` overrides.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VariantSpec {
    pub name: String,
    #[serde(default)]
    pub overrides: Vec<String>,
}

/// `[eval]`: the protocol of each finished run's final evaluation (the paper's validation
/// protocol at these betas, flown with the run's policy and by the pilot alone).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FinalEval {
    /// Betas from 0 to 1 in this step (`trainer eval --beta-step`; default the paper's 0.01).
    pub beta_step: Option<f32>,
    /// Or the betas themselves.
    pub betas: Option<Vec<f32>>,
    /// The evaluations flown beside it on the same betas for the lights' figures
    /// (`"needs-green"`, `"lights-hidden"`), each in `eval/final-<name>/`.
    #[serde(default)]
    pub also: Vec<LightsEval>,
}

impl FinalEval {
    /// The betas flown.
    pub fn betas(&self) -> Result<Vec<f32>, (String, String)> {
        match (&self.betas, self.beta_step) {
            (Some(_), Some(_)) => Err((
                "eval".into(),
                "give either betas or beta_step, not both".into(),
            )),
            (Some(b), None) => {
                if b.is_empty() || b.iter().any(|x| !(0.0..=1.0).contains(x)) {
                    return Err((
                        "eval.betas".into(),
                        "must be one or more betas in [0, 1]".into(),
                    ));
                }
                Ok(b.clone())
            }
            (None, step) => crate::protocol::betas(step.unwrap_or(0.01))
                .map_err(|e| ("eval.beta_step".into(), e)),
        }
    }
}

/// `[slurm]`: the job array `trainer sweep --emit slurm` writes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlurmSettings {
    /// `--job-name` (default `wingman-<file stem>`).
    pub job_name: Option<String>,
    /// `--time` of each array task (Slurm's format, e.g. `1-00:00:00`); a run longer than
    /// this is stopped for requeue before it and continues in the requeued task.
    pub time: String,
    /// `--mem` (e.g. `8G`; none: the cluster's default).
    pub mem: Option<String>,
    /// `--cpus-per-task` (default: `threads`).
    pub cpus_per_task: Option<usize>,
    pub partition: Option<String>,
    pub account: Option<String>,
    /// Array tasks running at once (`%K`; default: all).
    pub max_parallel: Option<usize>,
    /// Requeues of one task after a stop for requeue, at most (`SLURM_RESTART_COUNT`).
    pub max_requeues: u32,
    /// More `#SBATCH` options, each as on the command line (e.g. `--qos=normal`).
    pub sbatch: Vec<String>,
    /// The trainer binary on the cluster, relative to the sweep file's directory (default: the
    /// binary that writes the script).
    pub trainer: Option<PathBuf>,
}

impl Default for SlurmSettings {
    fn default() -> Self {
        Self {
            job_name: None,
            time: "1-00:00:00".into(),
            mem: None,
            cpus_per_task: None,
            partition: None,
            account: None,
            max_parallel: None,
            max_requeues: 20,
            sbatch: Vec::new(),
            trainer: None,
        }
    }
}

/// A Slurm time limit (`--time`) in minutes, rounded up: `M`, `M:S`, `H:M:S`, `D-H`, `D-H:M`
/// or `D-H:M:S`, every field whole; `None` for anything else or under a minute in all.
pub fn slurm_minutes(time: &str) -> Option<u64> {
    let num = |f: &str| -> Option<u64> {
        (!f.is_empty() && f.len() <= 9 && f.bytes().all(|b| b.is_ascii_digit()))
            .then(|| f.parse().ok())
            .flatten()
    };
    let (days, rest) = match time.split_once('-') {
        Some((d, rest)) => (Some(num(d)?), rest),
        None => (None, time),
    };
    let parts: Vec<u64> = rest.split(':').map(num).collect::<Option<_>>()?;
    let seconds = match (days, parts.as_slice()) {
        (None, [m]) => m * 60,
        (None, [m, s]) if *s < 60 => m * 60 + s,
        (None, [h, m, s]) | (Some(_), [h, m, s]) if *m < 60 && *s < 60 => h * 3600 + m * 60 + s,
        (Some(_), [h]) => h * 3600,
        (Some(_), [h, m]) if *m < 60 => h * 3600 + m * 60,
        _ => return None,
    } + days.unwrap_or(0) * 86_400;
    (seconds >= 60).then(|| seconds.div_ceil(60))
}

/// Whether `mem` is a Slurm `--mem` size: digits and an optional unit K, M, G or T.
pub fn is_slurm_memory(mem: &str) -> bool {
    let digits = mem.trim_end_matches(['K', 'M', 'G', 'T']);
    mem.len() - digits.len() <= 1
        && !digits.is_empty()
        && digits.bytes().all(|b| b.is_ascii_digit())
        && digits.bytes().any(|b| b != b'0')
}

/// Whether `name` may name a directory of its own: letters, digits, `.`, `_` and `-`, not
/// starting with `.` or `-`.
pub fn is_plain_name(name: &str) -> bool {
    let mut chars = name.chars();
    chars
        .next()
        .is_some_and(|c| c.is_ascii_alphanumeric() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'))
}

impl SweepFile {
    /// Reads and checks `path`; bad input naming the file and the field otherwise.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| bad_input(format!("sweep file {}: {e}", path.display())))?;
        let value: toml::Table = toml::from_str(&text)
            .map_err(|e| bad_input(format!("sweep file {}: {e}", path.display())))?;
        let file: Self =
            serde_path_to_error::deserialize(toml::Value::Table(value)).map_err(|e| {
                bad_input(format!(
                    "sweep file {}: field `{}`: {}",
                    path.display(),
                    e.path(),
                    e.inner()
                ))
            })?;
        file.validate().map_err(|(field, why)| {
            bad_input(format!(
                "sweep file {}: field `{field}`: {why}",
                path.display()
            ))
        })?;
        Ok(file.anchored(&crate::config::anchored(
            Path::new("."),
            path.parent().unwrap_or(Path::new(".")),
        )))
    }

    /// The file with its paths (`base`, `dir`, `slurm.trainer`, paths in overrides) made
    /// absolute against `dir`, the file's directory.
    fn anchored(mut self, dir: &Path) -> Self {
        use crate::config::{anchor_override, anchored};
        let paths = crate::train::config::TrainConfig::PATHS;
        self.base = anchored(dir, &self.base);
        self.dir = self.dir.map(|d| anchored(dir, &d));
        self.slurm.trainer = self.slurm.trainer.map(|t| anchored(dir, &t));
        let anchor = |os: &mut Vec<String>| {
            for o in os.iter_mut() {
                *o = anchor_override(o, paths, dir);
            }
        };
        anchor(&mut self.overrides);
        for v in &mut self.variants {
            anchor(&mut v.overrides);
        }
        self
    }

    /// The first offending field and why, if any.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let err = |f: String, why: &str| Err((f, why.to_string()));
        if self.variants.is_empty() {
            return err("variant".into(), "name at least one variant ([[variant]])");
        }
        for (i, v) in self.variants.iter().enumerate() {
            if !is_plain_name(&v.name) {
                return err(
                    format!("variant[{i}].name"),
                    "must be a plain name (letters, digits, `.`, `_`, `-`): it names a directory",
                );
            }
            if self.variants[..i].iter().any(|w| w.name == v.name) {
                return err(format!("variant[{i}].name"), "names another variant too");
            }
            check_overrides(&v.overrides)
                .map_err(|why| (format!("variant[{i}].overrides"), why))?;
        }
        check_overrides(&self.overrides).map_err(|why| ("overrides".to_string(), why))?;
        if self.seeds.is_empty() {
            return err("seeds".into(), "name at least one seed");
        }
        for (i, s) in self.seeds.iter().enumerate() {
            if self.seeds[..i].contains(s) {
                return err("seeds".into(), "each seed once");
            }
        }
        if self.threads == 0 {
            return err("threads".into(), "must be at least 1");
        }
        self.eval.betas()?;
        for (i, a) in self.eval.also.iter().enumerate() {
            if self.eval.also[..i].contains(a) {
                return err("eval.also".into(), "each evaluation once");
            }
        }
        let s = &self.slurm;
        if s.cpus_per_task == Some(0) {
            return err("slurm.cpus_per_task".into(), "must be at least 1");
        }
        if s.max_parallel == Some(0) {
            return err("slurm.max_parallel".into(), "must be at least 1");
        }
        if slurm_minutes(&s.time).is_none() {
            return err(
                "slurm.time".into(),
                "must be a Slurm time limit: minutes, MM:SS, HH:MM:SS, D-HH, D-HH:MM or \
                 D-HH:MM:SS (e.g. 1-00:00:00), at least a minute",
            );
        }
        if let Some(mem) = &s.mem
            && !is_slurm_memory(mem)
        {
            return err(
                "slurm.mem".into(),
                "must be a whole size with an optional unit K, M, G or T (e.g. 8G)",
            );
        }
        for (field, v) in [
            ("slurm.partition", &s.partition),
            ("slurm.account", &s.account),
        ] {
            if let Some(v) = v
                && (v.is_empty() || v.chars().any(|c| c.is_whitespace() || c == '#'))
            {
                return err(field.into(), "must be one word");
            }
        }
        if let Some(name) = &s.job_name
            && !is_plain_name(name)
        {
            return err(
                "slurm.job_name".into(),
                "must be a plain name (letters, digits, `.`, `_`, `-`)",
            );
        }
        for (i, o) in s.sbatch.iter().enumerate() {
            if !o.starts_with("--") || o.contains('\n') {
                return err(
                    format!("slurm.sbatch[{i}]"),
                    "each entry is one long sbatch option, e.g. --qos=normal",
                );
            }
        }
        Ok(())
    }
}

/// `--set` overrides: `KEY=VALUE`, and never `run.seed` (the sweep's seeds set it).
fn check_overrides(overrides: &[String]) -> Result<(), String> {
    for o in overrides {
        let Some((key, _)) = o.split_once('=') else {
            return Err(format!("`{o}`: expected KEY=VALUE, as for --set"));
        };
        if key.trim() == "run.seed" {
            return Err(format!("`{o}`: the seeds list sets run.seed"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<SweepFile, String> {
        let dir = std::env::temp_dir().join(format!(
            "wingman-sweepfile-{}-{:?}",
            std::process::id(),
            std::thread::current().id()
        ));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("s.toml");
        std::fs::write(&p, text).unwrap();
        let r = SweepFile::load(&p).map_err(|e| {
            assert_eq!(crate::error::exit_code(&e), 2);
            let msg = format!("{e:#}");
            assert!(msg.contains("s.toml"), "{msg}");
            msg
        });
        std::fs::remove_dir_all(&dir).unwrap();
        r
    }

    const GOOD: &str = r#"
base = "configs/smoke.toml"
seeds = [1, 2]
[[variant]]
name = "shared-td3"
overrides = ["learner.variant=shared-td3"]
[[variant]]
name = "standard-td3"
overrides = ["learner.variant=standard-td3"]
[eval]
betas = [0.5]
"#;

    #[test]
    fn a_sweep_file_reads_with_defaults() {
        let f = parse(GOOD).unwrap();
        assert_eq!(f.seeds, [1, 2]);
        assert_eq!(f.variants[1].name, "standard-td3");
        assert_eq!(f.threads, 2);
        assert_eq!(f.eval.betas().unwrap(), [0.5]);
        assert!(f.eval.also.is_empty());
        assert_eq!(f.slurm.max_requeues, 20);
        let also = GOOD.replace(
            "betas = [0.5]",
            "betas = [0.5]\nalso = [\"lights-hidden\", \"needs-green\"]",
        );
        assert_eq!(
            parse(&also).unwrap().eval.also,
            [LightsEval::LightsHidden, LightsEval::NeedsGreen]
        );
        let paper = FinalEval::default().betas().unwrap();
        assert_eq!(paper.len(), 101);
    }

    /// The base, the directory, the trainer and paths in overrides are the sweep file's, so a
    /// sweep reads the same from any working directory.
    #[test]
    fn paths_are_relative_to_the_sweep_file() {
        let dir =
            std::env::temp_dir().join(format!("wingman-sweepfile-paths-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("s.toml");
        let text = GOOD
            .replace(
                "base = \"configs/smoke.toml\"",
                "base = \"../smoke.toml\"\ndir = \"out\"",
            )
            .replace("[eval]", "[slurm]\ntrainer = \"bin/trainer\"\n[eval]")
            .replace(
                "overrides = [\"learner.variant=standard-td3\"]",
                "overrides = [\"learner.variant=standard-td3\", \"perception.encoder=enc\"]",
            );
        std::fs::write(&p, text).unwrap();
        let f = SweepFile::load(&p).unwrap();
        let parent = dir.parent().unwrap();
        assert_eq!(f.base, parent.join("smoke.toml"));
        assert_eq!(f.dir, Some(dir.join("out")));
        assert_eq!(f.slurm.trainer, Some(dir.join("bin/trainer")));
        let enc = format!("perception.encoder=\"{}\"", dir.join("enc").display());
        assert_eq!(
            f.variants[1].overrides,
            ["learner.variant=standard-td3".to_string(), enc]
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn slurm_times_and_sizes() {
        assert_eq!(slurm_minutes("1-00:00:00"), Some(1440));
        assert_eq!(slurm_minutes("90"), Some(90));
        assert_eq!(slurm_minutes("30:30"), Some(31));
        assert_eq!(slurm_minutes("02:00:00"), Some(120));
        assert_eq!(slurm_minutes("2-12"), Some(3600));
        assert_eq!(slurm_minutes("1-01:30"), Some(1530));
        for bad in [
            "half an hour",
            "",
            "1h",
            "1:60",
            "-5",
            "1:2:3:4",
            "0",
            "0:30",
            "1--2",
            "1-2:3:4:5",
        ] {
            assert_eq!(slurm_minutes(bad), None, "{bad}");
        }
        assert!(is_slurm_memory("8G") && is_slurm_memory("16000") && is_slurm_memory("512M"));
        for bad in ["8 GB", "G", "", "8GG", "0", "eight", "-1G"] {
            assert!(!is_slurm_memory(bad), "{bad}");
        }
    }

    #[test]
    fn bad_sweep_files_name_the_field() {
        let cases: [(&str, &str, &str); 12] = [
            (
                "betas = [0.5]",
                "betas = [0.5]\nalso = [\"needs-green\", \"needs-green\"]",
                "eval.also",
            ),
            (
                "betas = [0.5]",
                "betas = [0.5]\nalso = [\"lights-off\"]",
                "eval.also",
            ),
            ("seeds = [1, 2]", "seeds = [1, 1]", "seeds"),
            ("seeds = [1, 2]", "seeds = []", "seeds"),
            (
                "name = \"standard-td3\"",
                "name = \"shared-td3\"",
                "variant[1].name",
            ),
            (
                "name = \"standard-td3\"",
                "name = \"a/b\"",
                "variant[1].name",
            ),
            ("betas = [0.5]", "betas = [1.5]", "eval.betas"),
            (
                "betas = [0.5]",
                "betas = [0.5]\n[slurm]\ntime = \"half an hour\"",
                "slurm.time",
            ),
            (
                "betas = [0.5]",
                "betas = [0.5]\n[slurm]\nmem = \"8 GB\"",
                "slurm.mem",
            ),
            (
                "betas = [0.5]",
                "betas = [0.5]\n[slurm]\npartition = \"gpu cpu\"",
                "slurm.partition",
            ),
            ("betas = [0.5]", "betaz = [0.5]", "betaz"),
            (
                "overrides = [\"learner.variant=standard-td3\"]",
                "overrides = [\"run.seed=3\"]",
                "variant[1].overrides",
            ),
        ];
        for (from, to, field) in cases {
            let msg = parse(&GOOD.replace(from, to)).unwrap_err();
            assert!(msg.contains(field), "{to}: {msg}");
        }
    }

    #[test]
    fn plain_names() {
        assert!(is_plain_name("shared-td3") && is_plain_name("a.b_c"));
        assert!(!is_plain_name("") && !is_plain_name("-x") && !is_plain_name(".."));
        assert!(!is_plain_name("a/b") && !is_plain_name("a b"));
    }
}
