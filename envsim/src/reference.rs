//! The reference assistants, in one place: checks of the assisted path ([`Mirror`] repeats the
//! pilot, [`Zero`] does nothing) and the privileged scripted [`Guide`], the upper reference, set
//! up by its [`GuideSettings`]; [`Reference`] names them for the command line and builds one
//! for an env config.

use crate::config::EnvConfig;
pub use crate::guide::{Guide, GuideSettings};
use crate::obs::{AssistantAction, Observation};
use crate::validation::Assistant;

/// A reference assistant by name.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Reference {
    /// No assistant: the assisted flight is the pilot alone.
    None,
    /// Repeats the pilot's own action ([`Mirror`]).
    Mirror,
    /// No motion, no lights, no photo ([`Zero`]).
    Zero,
    /// The privileged scripted guide ([`Guide`]) as its settings describe it (the default:
    /// acting everywhere, without red).
    Guide(GuideSettings),
}

impl Reference {
    pub const ALL: [Reference; 4] = [
        Reference::None,
        Reference::Mirror,
        Reference::Zero,
        Reference::Guide(GuideSettings::DEFAULT),
    ];

    pub fn name(self) -> &'static str {
        match self {
            Reference::None => "none",
            Reference::Mirror => "mirror",
            Reference::Zero => "zero",
            Reference::Guide(_) => "guide",
        }
    }

    /// The guide's settings (`None` for the other references).
    pub fn guide_settings(self) -> Option<GuideSettings> {
        match self {
            Reference::Guide(settings) => Some(settings),
            _ => None,
        }
    }

    /// The reference of this name (the guide with its default settings).
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.name() == name)
    }

    /// The assistant for `cfg` (`None` for [`Reference::None`]).
    pub fn build(self, cfg: &EnvConfig) -> Option<Box<dyn Assistant + Send>> {
        match self {
            Reference::None => None,
            Reference::Mirror => Some(Box::new(Mirror::new(cfg))),
            Reference::Zero => Some(Box::new(Zero)),
            Reference::Guide(settings) => Some(Box::new(settings.guide(cfg))),
        }
    }
}

/// A reference assistant that repeats the pilot's own action: its velocity and yaw rate (in
/// the assistant's normalised units, clamped to its [-1, 1] range) and its photo request; no
/// lights. Blended half and half with the pilot's, the command is the pilot's own whenever the
/// pilot stays within the assistant's range, and a photo is captured exactly when the pilot
/// requests it, so the protocol reproduces the unassisted pilot's figures: it checks the
/// assisted path itself. One rule of assisted flight remains: the pilot's goal estimate moves
/// with the difference between the assistant's motion and its own stick (the paper's alpha
/// term), and the applied action the mirror repeats carries the stick's jitter, so the
/// estimate drifts by `alpha * jitter / K_alpha` a step (nothing without jitter).
#[derive(Clone, Debug)]
pub struct Mirror {
    speed_scale: f32,
    yaw_rate_scale: f32,
}

impl Mirror {
    pub fn new(cfg: &EnvConfig) -> Self {
        Self {
            speed_scale: cfg.controller.assistant_speed_scale,
            yaw_rate_scale: cfg.controller.assistant_yaw_rate_scale,
        }
    }
}

impl Assistant for Mirror {
    fn act(&mut self, obs: &[Observation]) -> Vec<AssistantAction> {
        let c = |x: f32| x.clamp(-1.0, 1.0);
        obs.iter()
            .map(|o| {
                let p = o.actor.pilot;
                let v = p.velocity / self.speed_scale;
                AssistantAction {
                    velocity: crate::math::Vec3::new(c(v.x), c(v.y), c(v.z)),
                    yaw_rate: c(p.yaw_rate / self.yaw_rate_scale),
                    photo: if p.photo { 1.0 } else { -1.0 },
                    red: -1.0,
                    green: -1.0,
                }
            })
            .collect()
    }
}

/// A reference assistant that does nothing: no motion, no lights, no photo. Blending halves
/// the pilot's command and no photo is ever captured, so it shows what blending alone costs.
#[derive(Clone, Copy, Debug, Default)]
pub struct Zero;

impl Assistant for Zero {
    fn act(&mut self, obs: &[Observation]) -> Vec<AssistantAction> {
        let off = AssistantAction {
            photo: -1.0,
            red: -1.0,
            green: -1.0,
            ..AssistantAction::default()
        };
        vec![off; obs.len()]
    }
}
