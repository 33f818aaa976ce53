//! Seeing what an assistant does: a flight in Foxglove's well-known types
//! ([`topics`]: the arena in 3D with the goal, the pilot's estimate, the UAV, its trajectory and
//! lights; the transform tree; both cameras; the assistant's latent; per-step plots; events),
//! recorded per flight of an evaluation ([`record`], `trainer eval --record`) or served live for
//! one training env ([`live`], `trainer train --live`), and pictures for reading without a
//! viewer ([`topdown`]: a top-down PNG of both flights of a pilot, a GIF of the assisted one).
//! [`frame`] reads one step of a flight from the env without changing it.

pub mod frame;
pub mod live;
pub mod record;
pub mod topdown;
pub mod topics;
