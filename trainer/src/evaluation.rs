//! Evaluation: the paper's validation protocol flown twice on the same env config and seeds,
//! once with an assistant beside the simulated pilot and once by the pilot alone, so that every
//! assisted figure has its unassisted counterpart measured in the same command, and the two
//! flights pair task by task. The figures are defined in `envsim::validation`; the trainer's
//! summaries of them (intervals, skill bands, failure causes, lights, paired tests) in
//! [`crate::protocol`].
//!
//! The assistants ([`Flier`]): a trained policy ([`PolicyAssistant`], the policy runtime), a
//! reference ([`Reference`]) or any other [`Assistant`]. [`evaluate`] is the one function that
//! flies them: `trainer eval`, a sweep's final evaluation, `trainer baseline` and evaluation
//! during training all call it; [`write_outputs`] writes what `trainer eval` and a sweep's
//! final evaluation leave in their output directory, [`EvalSummary`] its `--json` line.

use crate::fsio::write_atomic;
use crate::metrics::{
    EVAL_BAND_TOPIC, EVAL_BETA_TOPIC, EVAL_SUMMARY_TOPIC, EvalBandRecord, EvalBetaRecord,
    EvalSummaryRecord,
};
use crate::plot::{Band, Line, Panel, Stack, write_plot};
use crate::protocol::{self, BandFigures, Figures, PairedFigures, PaperFigures};
pub use crate::runtime::PolicyAssistant;
use crate::viz::record::Recorder;
use envsim::EnvConfig;
use envsim::env::FailureCause;
use envsim::obs::TaskKind;
pub use envsim::reference::Reference;
use envsim::validation::{self, Assistant, Protocol, ValidationReport, Watcher};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

/// What flies beside the pilot in the assisted flight.
pub enum Flier<'a> {
    /// A trained policy: one runtime per thread; the protocol's pilot seeds are flown on as
    /// many threads at once as there are runtimes (the figures do not depend on how many).
    Policy(&'a mut [PolicyAssistant]),
    Reference(Reference),
}

/// Threads for the pilot seeds of `protocol`: one per seed, at most the machine's cores.
pub fn seed_threads(protocol: &Protocol) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    (protocol.pilot_seeds.max(1) as usize).min(cores)
}

/// One flight of the protocol and its wall time.
#[derive(Clone, Debug)]
pub struct Flight {
    pub report: ValidationReport,
    pub seconds: f64,
}

/// Both flights of the protocol.
#[derive(Clone, Debug)]
pub struct Evaluation {
    pub assisted: ValidationReport,
    pub unassisted: ValidationReport,
    pub assisted_seconds: f64,
    pub unassisted_seconds: f64,
    /// Flights flown: 2, or 1 for [`Reference::None`], whose assisted flight is the pilot alone
    /// (0 more when the pilot alone was given).
    pub flights: usize,
}

impl Evaluation {
    /// Episodes flown and their wall time, over the flights flown.
    pub fn flown(&self) -> (u32, f64) {
        match self.flights {
            1 => (self.unassisted.episodes, self.unassisted_seconds),
            _ => (
                self.assisted.episodes + self.unassisted.episodes,
                self.assisted_seconds + self.unassisted_seconds,
            ),
        }
    }
}

/// Flights [`evaluate`] flies for `flier` when it flies the pilot alone too.
pub fn flights(flier: &Flier<'_>) -> usize {
    match flier {
        Flier::Reference(Reference::None) => 1,
        _ => 2,
    }
}

/// An evaluation given up before its last episode because its `stop` flag was raised (a
/// signal): nothing of it is written, since part of the protocol compares with nothing.
#[derive(Debug)]
pub struct EvaluationStopped;

impl std::fmt::Display for EvaluationStopped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("the evaluation was stopped before its last episode")
    }
}

impl std::error::Error for EvaluationStopped {}

/// One flight of the protocol, its pilot seeds on `assistants.len()` threads (`None`: the
/// pilot alone); `progress(done)` after every finished episode; [`EvaluationStopped`] once
/// `stop` is set.
fn fly(
    env: &EnvConfig,
    protocol: &Protocol,
    assistants: Vec<Option<&mut (dyn Assistant + Send)>>,
    watch: Watch<'_>,
    progress: &(dyn Fn(usize) + Sync),
) -> anyhow::Result<Flight> {
    let start = Instant::now();
    let report = validation::run_stoppable(
        env,
        protocol,
        assistants,
        watch.watcher,
        watch.stop,
        &|d, _| progress(d),
    )
    .map_err(|e| crate::error::bad_input(format!("field `env.{}`: {}", e.field, e.reason)))?
    .ok_or(EvaluationStopped)?;
    Ok(Flight {
        report,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// One flight of the protocol with `flier` (the pilot alone for [`Reference::None`]).
pub fn fly_with(
    env: &EnvConfig,
    protocol: &Protocol,
    flier: Flier<'_>,
    progress: &(dyn Fn(usize) + Sync),
) -> anyhow::Result<Flight> {
    let never = AtomicBool::new(false);
    let watch = Watch {
        watcher: None,
        stop: &never,
    };
    fly_watched(env, protocol, flier, watch, progress)
}

/// What a flight shows its episodes to, and the flag that stops it.
#[derive(Clone, Copy)]
struct Watch<'a> {
    watcher: Option<&'a dyn Watcher>,
    stop: &'a AtomicBool,
}

/// [`fly_with`], watched.
fn fly_watched(
    env: &EnvConfig,
    protocol: &Protocol,
    flier: Flier<'_>,
    watch: Watch<'_>,
    progress: &(dyn Fn(usize) + Sync),
) -> anyhow::Result<Flight> {
    match flier {
        Flier::Policy(ps) => {
            let assistants = ps
                .iter_mut()
                .map(|p| Some(p as &mut (dyn Assistant + Send)))
                .collect();
            let flown = fly(env, protocol, assistants, watch, progress)?;
            if let Some(e) = ps.iter_mut().find_map(|p| p.take_error()) {
                return Err(e.context("the assistant failed during the validation protocol"));
            }
            Ok(flown)
        }
        Flier::Reference(r) => {
            let mut built: Vec<_> = (0..seed_threads(protocol)).map(|_| r.build(env)).collect();
            let assistants = built
                .iter_mut()
                .map(|b| {
                    b.as_mut()
                        .map(|a| a.as_mut() as &mut (dyn Assistant + Send))
                })
                .collect();
            fly(env, protocol, assistants, watch, progress)
        }
    }
}

/// Flies `protocol` on `env` with `flier` and by the pilot alone (unless `alone` gives that
/// flight, or `flier` is [`Reference::None`], whose flight is the same); the pilot alone flies
/// on a thread of its own beside the assisted flight. `progress(done, total)` counts the
/// episodes of the flights flown.
pub fn evaluate(
    env: &EnvConfig,
    protocol: &Protocol,
    flier: Flier<'_>,
    alone: Option<&Flight>,
    progress: impl Fn(usize, usize) + Sync,
) -> anyhow::Result<Evaluation> {
    let never = AtomicBool::new(false);
    evaluate_recorded(env, protocol, flier, alone, None, &never, progress)
}

/// [`evaluate`] with `recorder` recording its episodes of both flights (the figures are the
/// same), given up with [`EvaluationStopped`] once `stop` is set.
pub fn evaluate_recorded(
    env: &EnvConfig,
    protocol: &Protocol,
    flier: Flier<'_>,
    alone: Option<&Flight>,
    recorder: Option<&Recorder>,
    stop: &AtomicBool,
    progress: impl Fn(usize, usize) + Sync,
) -> anyhow::Result<Evaluation> {
    let (watch_assisted, watch_alone) = (
        recorder.map(|r| r.watch(true)),
        recorder.map(|r| r.watch(false)),
    );
    let watches_assisted = Watch {
        watcher: watch_assisted.as_ref().map(|w| w as &dyn Watcher),
        stop,
    };
    let watches_alone = Watch {
        watcher: watch_alone.as_ref().map(|w| w as &dyn Watcher),
        stop,
    };
    let episodes = protocol.episodes();
    let none = matches!(flier, Flier::Reference(Reference::None));
    let flights = if alone.is_some() {
        usize::from(!none)
    } else {
        flights(&flier)
    };
    let total = flights.max(1) * episodes;
    let (done_alone, done_assisted) = (AtomicUsize::new(0), AtomicUsize::new(0));
    let tick = || {
        progress(
            done_alone.load(Ordering::Relaxed) + done_assisted.load(Ordering::Relaxed),
            total,
        )
    };
    let (unassisted, assisted) = std::thread::scope(|scope| -> anyhow::Result<_> {
        let pilot_alone = match alone {
            Some(_) => None,
            None => Some(scope.spawn(|| {
                let alone = (0..seed_threads(protocol)).map(|_| None).collect();
                fly(env, protocol, alone, watches_alone, &|d| {
                    done_alone.store(d, Ordering::Relaxed);
                    tick()
                })
            })),
        };
        let assisted = if none {
            None
        } else {
            Some(fly_watched(env, protocol, flier, watches_assisted, &|d| {
                done_assisted.store(d, Ordering::Relaxed);
                tick()
            }))
        };
        let unassisted = match (pilot_alone, alone) {
            (Some(h), _) => h.join().expect("the pilot-alone flight panicked")?,
            (None, Some(f)) => f.clone(),
            (None, None) => unreachable!(),
        };
        Ok((unassisted, assisted.transpose()?))
    })?;
    let assisted = assisted.unwrap_or_else(|| unassisted.clone());
    Ok(Evaluation {
        assisted: assisted.report,
        unassisted: unassisted.report,
        assisted_seconds: assisted.seconds,
        unassisted_seconds: unassisted.seconds,
        flights,
    })
}

/// [`evaluate`] with the pilot alone, behind a progress bar of its episodes named `label`.
pub fn evaluate_with_progress(
    label: &str,
    env: &EnvConfig,
    protocol: &Protocol,
    flier: Flier<'_>,
) -> anyhow::Result<Evaluation> {
    record_with_progress(label, env, protocol, flier, None, &AtomicBool::new(false))
}

/// [`evaluate_with_progress`] with `recorder` recording its episodes of both flights, given
/// up with [`EvaluationStopped`] once `stop` is set.
pub fn record_with_progress(
    label: &str,
    env: &EnvConfig,
    protocol: &Protocol,
    flier: Flier<'_>,
    recorder: Option<&Recorder>,
    stop: &AtomicBool,
) -> anyhow::Result<Evaluation> {
    let total = (flights(&flier) * protocol.episodes()) as u64;
    let progress = crate::progress::Shared::new(label, total);
    let e = evaluate_recorded(env, protocol, flier, None, recorder, stop, |done, _| {
        progress.set(done as u64)
    })?;
    progress.finish();
    Ok(e)
}

/// Where a trained policy came from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PolicyOrigin {
    pub variant: String,
    pub iteration: u64,
    pub checkpoint: u64,
}

/// The label of a trained policy in logs and plots.
pub fn policy_label(t: &PolicyOrigin) -> String {
    format!("{} after {} iterations", t.variant, t.iteration)
}

/// How the protocol's pilots were set up: their feedback type, whether they saw the lights,
/// how many pilots flew each mission and beta, their seed base, the skill bands' edges.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pilots {
    pub feedback: String,
    pub lights: String,
    pub pilot_seeds: u32,
    /// The seed base of the pilots (the validation protocol's 1000, or the evaluation during
    /// training's `eval.seeds` for `trainer eval --selection`).
    #[serde(default = "validation_seeds")]
    pub seeds: u64,
    pub band_edges: [f32; 2],
}

fn validation_seeds() -> u64 {
    envsim::EpisodeSpec::VALIDATION_SEEDS
}

impl Pilots {
    pub fn of(env: &EnvConfig, protocol: &Protocol, band_edges: [f32; 2]) -> Self {
        Self {
            feedback: env.pilot.validation_feedback.name().into(),
            lights: if env.pilot.sees_lights {
                "shown"
            } else {
                "hidden"
            }
            .into(),
            pilot_seeds: protocol.pilot_seeds,
            seeds: protocol.seeds,
            band_edges,
        }
    }

    /// The paper's validation pilots: one per mission and beta, seeded as the protocol's, who
    /// may react to the lights and see them (band edges aside, which only group the figures).
    pub fn are_the_papers(&self) -> bool {
        let d = Self::default();
        self.feedback == d.feedback
            && self.lights == d.lights
            && self.pilot_seeds == d.pilot_seeds
            && self.seeds == d.seeds
    }
}

impl Default for Pilots {
    fn default() -> Self {
        Self {
            feedback: "may-react".into(),
            lights: "shown".into(),
            pilot_seeds: 1,
            seeds: validation_seeds(),
            band_edges: protocol::DEFAULT_BAND_EDGES,
        }
    }
}

/// One of the two evaluations beside the paper's pilots that the lights' figures need: the
/// same protocol flown by pilots who need green to progress (`trainer eval --feedback
/// needs-green`), whose success beside the paper's pilots' says whether the assistant shows
/// green where it is needed, and by pilots who never see the lights (`--lights hidden`), whose
/// inspection time beside the paper's pilots' says what showing the lights saves.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LightsEval {
    NeedsGreen,
    LightsHidden,
}

impl LightsEval {
    /// Its name in sweep files, and the suffix of its evaluation directory.
    pub fn name(self) -> &'static str {
        match self {
            Self::NeedsGreen => "needs-green",
            Self::LightsHidden => "lights-hidden",
        }
    }

    /// The validation pilots of `env` changed to this evaluation's: needs green (lights
    /// shown), or the config's feedback type with the lights hidden.
    pub fn apply(self, env: &mut EnvConfig) {
        match self {
            Self::NeedsGreen => {
                env.pilot.validation_feedback = envsim::pilot::ValidationFeedback::NeedsGreen;
                env.pilot.sees_lights = true;
            }
            Self::LightsHidden => env.pilot.sees_lights = false,
        }
    }

    /// Whether pilots `p` are this evaluation's beside the paper's pilots `paper` (the same
    /// seeds and count; the feedback type and the lights as [`Self::apply`] sets them).
    pub fn flown_by(self, p: &Pilots, paper: &Pilots) -> bool {
        let (feedback, lights) = match self {
            Self::NeedsGreen => ("needs-green", "shown"),
            Self::LightsHidden => (paper.feedback.as_str(), "hidden"),
        };
        p.feedback == feedback
            && p.lights == lights
            && p.pilot_seeds == paper.pilot_seeds
            && p.seeds == paper.seeds
    }
}

/// A second assistant flown on the same pilots and seeds (`trainer eval A --against B`) and
/// the paired comparison of the first against it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Against {
    pub assistant: String,
    pub target: Option<String>,
    pub landing_success: f32,
    pub inspection_success: f32,
    pub landing_success_ci: [f32; 2],
    pub inspection_success_ci: [f32; 2],
    pub seconds: f64,
    /// How the guide was set up (`--against guide` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guide: Option<envsim::guide::GuideSettings>,
    /// First: the evaluated assistant; second: this one.
    pub paired: PairedFigures,
    pub figures: Figures,
}

impl Against {
    pub fn new(
        assistant: &str,
        target: Option<String>,
        first: &ValidationReport,
        other: &Flight,
    ) -> anyhow::Result<Self> {
        let figures = Figures::of(&other.report);
        let paired = protocol::paired(&first.tasks, &other.report.tasks)
            .map_err(|e| anyhow::anyhow!("--against: {e}"))?;
        Ok(Self {
            assistant: assistant.into(),
            target,
            landing_success: figures.landing.success,
            inspection_success: figures.inspection.success,
            landing_success_ci: figures.landing.success_ci,
            inspection_success_ci: figures.inspection.success_ci,
            seconds: other.seconds,
            guide: None,
            paired,
            figures,
        })
    }
}

/// An evaluation's figures and what was flown: `trainer eval`'s `--json` line and
/// `summary.json`, which a sweep's final evaluation writes too and `trainer compare` reads.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    /// The assisted flight's figures, averaged over betas, with their 95 % Wilson intervals
    /// over the tasks flown.
    pub landing_success: f32,
    pub inspection_success: f32,
    #[serde(default)]
    pub landing_success_ci: [f32; 2],
    #[serde(default)]
    pub inspection_success_ci: [f32; 2],
    pub capture_request_ratio: Option<f32>,
    pub request_to_capture_steps: Option<f32>,
    /// The pilot alone on the same env config and seeds, measured in the same command.
    pub unassisted_landing_success: f32,
    pub unassisted_inspection_success: f32,
    #[serde(default)]
    pub unassisted_landing_success_ci: [f32; 2],
    #[serde(default)]
    pub unassisted_inspection_success_ci: [f32; 2],
    /// The assisted flight against the pilot alone, task by task (McNemar's exact test).
    #[serde(default)]
    pub vs_unassisted: Option<PairedFigures>,
    /// The paper's unassisted pilot.
    pub paper_unassisted_landing_success: f32,
    pub paper_unassisted_inspection_success: f32,
    /// The paper's figures for the policy's variant (policies only).
    #[serde(flatten)]
    pub paper: Option<PaperFigures>,
    pub assistant: String,
    /// How the guide was set up (`--assistant guide` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guide: Option<envsim::guide::GuideSettings>,
    pub target: Option<String>,
    pub variant: Option<String>,
    pub iteration: Option<u64>,
    pub checkpoint: Option<u64>,
    /// How many betas were flown, and which.
    pub betas: usize,
    #[serde(default)]
    pub beta_values: Vec<f32>,
    #[serde(default)]
    pub pilots: Pilots,
    pub episodes: u32,
    pub seconds: f64,
    pub assisted_seconds: f64,
    pub unassisted_seconds: f64,
    pub out: String,
    pub assisted: Figures,
    pub unassisted: Figures,
    /// Both flights per skill band.
    #[serde(default)]
    pub bands: Vec<BandFigures>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub against: Option<Against>,
    /// The recorded flights' files (`trainer eval --record`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub recordings: Vec<String>,
}

impl EvalSummary {
    /// The figures of `e`, flown on `protocol` by `assistant` (`policy` or a reference's
    /// name) of `target` with `pilots`; `trained` for a policy.
    pub fn new(
        assistant: &str,
        target: Option<String>,
        trained: Option<&PolicyOrigin>,
        protocol: &Protocol,
        pilots: Pilots,
        e: &Evaluation,
        out: &Path,
    ) -> Self {
        let (assisted, unassisted) = (Figures::of(&e.assisted), Figures::of(&e.unassisted));
        let (episodes, seconds) = e.flown();
        let bands = protocol::bands(&e.assisted, &e.unassisted, pilots.band_edges);
        Self {
            landing_success: assisted.landing.success,
            inspection_success: assisted.inspection.success,
            landing_success_ci: assisted.landing.success_ci,
            inspection_success_ci: assisted.inspection.success_ci,
            capture_request_ratio: assisted.capture_request_ratio,
            request_to_capture_steps: assisted.request_to_capture_steps,
            unassisted_landing_success: unassisted.landing.success,
            unassisted_inspection_success: unassisted.inspection.success,
            unassisted_landing_success_ci: unassisted.landing.success_ci,
            unassisted_inspection_success_ci: unassisted.inspection.success_ci,
            vs_unassisted: protocol::paired(&e.assisted.tasks, &e.unassisted.tasks).ok(),
            paper_unassisted_landing_success: protocol::PAPER_LANDING_SUCCESS,
            paper_unassisted_inspection_success: protocol::PAPER_INSPECTION_SUCCESS,
            paper: trained.and_then(|t| protocol::paper_figures(&t.variant)),
            assistant: assistant.into(),
            guide: None,
            target,
            variant: trained.map(|t| t.variant.clone()),
            iteration: trained.map(|t| t.iteration),
            checkpoint: trained.map(|t| t.checkpoint),
            betas: protocol.betas.len(),
            beta_values: protocol.betas.clone(),
            pilots,
            episodes,
            seconds,
            assisted_seconds: e.assisted_seconds,
            unassisted_seconds: e.unassisted_seconds,
            out: out.display().to_string(),
            assisted,
            unassisted,
            bands,
            against: None,
            recordings: Vec::new(),
        }
    }

    /// Reads a `summary.json` of [`write_outputs`]; bad input naming the file otherwise.
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| crate::error::bad_input(format!("{}: {e}", path.display())))?;
        serde_json::from_str(&text)
            .map_err(|e| crate::error::bad_input(format!("{}: {e}", path.display())))
    }
}

/// The summary's file name in an evaluation's output directory.
pub const SUMMARY_FILE: &str = "summary.json";

/// The outputs of an evaluation in `out`: `assisted.csv` and `unassisted.csv` (per beta),
/// `bands.csv`, `failures.csv`, `eval.mcap`, `success.png`, `lights.png`, `failures.png` and
/// `summary.json`.
pub fn write_outputs(
    out: &Path,
    e: &Evaluation,
    summary: &EvalSummary,
    label: &str,
) -> anyhow::Result<()> {
    let write = |name: &str, bytes: &[u8]| {
        let path = out.join(name);
        write_atomic(&path, bytes)
            .map_err(|err| crate::error::bad_input(format!("{}: {err:#}", path.display())))
    };
    write("assisted.csv", protocol::csv(&e.assisted).as_bytes())?;
    write("unassisted.csv", protocol::csv(&e.unassisted).as_bytes())?;
    write("bands.csv", protocol::bands_csv(&summary.bands).as_bytes())?;
    write(
        "failures.csv",
        protocol::failures_csv(&summary.assisted, &summary.unassisted, &summary.bands).as_bytes(),
    )?;
    let mut log = crate::mcaplog::Logger::new(&out.join("eval.mcap"))?;
    for (flight, report) in [("assisted", &e.assisted), ("unassisted", &e.unassisted)] {
        for (i, b) in report.per_beta.iter().enumerate() {
            let record = EvalBetaRecord::of(flight, b);
            log.log(EVAL_BETA_TOPIC, i as u64, &record)?;
        }
    }
    for (i, b) in summary.bands.iter().enumerate() {
        log.log(EVAL_BAND_TOPIC, i as u64, &EvalBandRecord::of(b))?;
    }
    log.log(
        EVAL_SUMMARY_TOPIC,
        0,
        &EvalSummaryRecord::of(&summary.assisted, &summary.unassisted),
    )?;
    log.finish()?;
    write_plot(&out.join("success.png"), &success_panels(e, summary, label))?;
    write_plot(&out.join("lights.png"), &light_panels(&e.assisted))?;
    write_plot(&out.join("failures.png"), &failure_panels(summary))?;
    // Last: its presence marks a complete evaluation.
    write(
        SUMMARY_FILE,
        serde_json::to_string_pretty(summary)?.as_bytes(),
    )
}

/// Success against beta, as the paper's ablation figure: the assisted and unassisted flights
/// with their 95 % Wilson intervals per beta, the paper's averages as flat reference lines.
fn success_panels(e: &Evaluation, s: &EvalSummary, label: &str) -> Vec<Panel> {
    let curve = |r: &ValidationReport, k: TaskKind| {
        r.per_beta
            .iter()
            .map(|b| (b.beta as f64, 100.0 * b.kind(k).rate() as f64))
            .collect::<Vec<_>>()
    };
    let interval = |r: &ValidationReport, k: TaskKind| {
        r.per_beta
            .iter()
            .map(|b| {
                let f = b.kind(k);
                let [lo, hi] = crate::stats::wilson(f.successes, f.tasks, crate::stats::Z95);
                (b.beta as f64, 100.0 * lo, 100.0 * hi)
            })
            .collect::<Vec<_>>()
    };
    let flat = |y: f32| vec![(0.0, 100.0 * y as f64), (1.0, 100.0 * y as f64)];
    let panel = |title: &'static str, k: TaskKind, paper: Option<f32>, paper_alone: f32| {
        let lines: Vec<Line> = vec![
            (format!("assisted ({label})"), curve(&e.assisted, k)),
            ("pilot alone".into(), curve(&e.unassisted, k)),
        ];
        let mut references: Vec<Line> = Vec::new();
        if let Some(p) = paper {
            references.push((
                format!("paper: assisted average {:.1} %", 100.0 * p),
                flat(p),
            ));
        }
        references.push((
            format!("paper: pilot alone average {:.1} %", 100.0 * paper_alone),
            flat(paper_alone),
        ));
        let bands = vec![
            Band {
                line: 0,
                name: "assisted, 95 % interval".into(),
                points: interval(&e.assisted, k),
            },
            Band {
                line: 1,
                name: "pilot alone, 95 % interval".into(),
                points: interval(&e.unassisted, k),
            },
        ];
        Panel {
            y_range: Some((-2.0, 102.0)),
            bands,
            references,
            ..Panel::new(title, "beta (pilot skill)", "success rate, %", lines)
        }
    };
    vec![
        panel(
            "landing success",
            TaskKind::Land,
            s.paper.map(|p| p.paper_landing_success),
            protocol::PAPER_LANDING_SUCCESS,
        ),
        panel(
            "inspection success",
            TaskKind::Inspect,
            s.paper.map(|p| p.paper_inspection_success),
            protocol::PAPER_INSPECTION_SUCCESS,
        ),
    ]
}

/// The assisted flight's lights against beta, per task kind: the share of steps with green
/// and with red, green precision and recall, red precision and recall.
fn light_panels(r: &ValidationReport) -> Vec<Panel> {
    let panel = |title: &'static str, k: TaskKind| {
        type Ratio = fn(&validation::LightCounts) -> Option<f32>;
        let series: [(&str, Ratio); 6] = [
            ("green, share of steps", |l| l.green_share()),
            ("red, share of steps", |l| l.red_share()),
            ("green precision (placed when green)", |l| {
                l.green_precision()
            }),
            ("green recall (green when placed)", |l| l.green_recall()),
            ("red precision (misdirected when red)", |l| {
                l.red_precision()
            }),
            ("red recall (red when misdirected)", |l| l.red_recall()),
        ];
        let lines = series
            .iter()
            .map(|(name, f)| {
                let pts = r
                    .per_beta
                    .iter()
                    .filter_map(|b| f(&b.kind(k).lights).map(|v| (b.beta as f64, 100.0 * v as f64)))
                    .collect();
                (name.to_string(), pts)
            })
            .collect();
        Panel {
            y_range: Some((0.0, 100.0)),
            ..Panel::new(title, "beta (pilot skill)", "%", lines)
        }
    };
    vec![
        panel("lights during landings (assisted)", TaskKind::Land),
        panel("lights during inspections (assisted)", TaskKind::Inspect),
    ]
}

/// Failed tasks by cause as stacked bars, per task kind: the assisted and the unassisted
/// flight side by side for all betas and for each skill band.
fn failure_panels(s: &EvalSummary) -> Vec<Panel> {
    let panel = |title: &'static str, k: TaskKind| {
        let kind = |f: &Figures| match k {
            TaskKind::Land => f.landing.clone(),
            TaskKind::Inspect => f.inspection.clone(),
        };
        let mut groups: Vec<(String, &Figures, &Figures)> =
            vec![("all".into(), &s.assisted, &s.unassisted)];
        for b in &s.bands {
            groups.push((b.band.clone(), &b.assisted, &b.unassisted));
        }
        let mut stacks = Vec::new();
        for (g, (name, a, u)) in groups.iter().enumerate() {
            for (j, (flight, f)) in [("assisted", a), ("alone", u)].iter().enumerate() {
                let ks = kind(f);
                let n = ks.tasks.max(1) as f64;
                stacks.push(Stack {
                    x: g as f64 * 3.0 + j as f64,
                    label: format!("{name}: {flight}"),
                    segments: FailureCause::ALL
                        .iter()
                        .map(|&c| 100.0 * ks.failures.get(c) as f64 / n)
                        .collect(),
                });
            }
        }
        Panel {
            y_range: Some((0.0, 100.0)),
            stacks,
            stack_names: FailureCause::ALL.iter().map(|c| c.name().into()).collect(),
            ..Panel::new(
                title,
                "skill band: assisted | pilot alone",
                "failed tasks, % of tasks",
                Vec::new(),
            )
        }
    };
    vec![
        panel("why landings failed", TaskKind::Land),
        panel("why inspections failed", TaskKind::Inspect),
    ]
}
