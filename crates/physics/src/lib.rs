//! The DEM engine, with no I/O: periodic deformable cell, material, contact
//! laws, neighbour search, integrator, stress.

pub mod cell;
pub mod contact;
pub mod error;
// the engine's own loops and their data layout (`System` runs them on its
// private neighbour list): nothing outside the engine reaches them; the
// instruction-set switch (`simd`) and the thread team (`team`) stay public
// for the bench, the runner and the tests
pub(crate) mod gather;
pub(crate) mod integrate;
pub(crate) mod kernel;
pub mod linear_response;
pub mod material;
pub mod neighbor;
pub mod ordering;
pub mod packing;
pub(crate) mod pair_passes;
pub(crate) mod par;
pub mod particles;
pub mod relax;
pub mod rng;
pub mod simd;
pub(crate) mod soa;
pub mod stability;
pub mod strain_field;
pub mod stress;
pub mod system;
pub mod team;

pub use cell::Cell;
pub use error::PhysicsError;
pub use material::Material;
pub use particles::Particles;
pub use stress::Stress;
pub use system::{EngineParams, System};

/// Version of the physics: bump whenever a change alters results, so that
/// content-addressed checkpoints computed before it are not reused.
pub const PHYSICS_VERSION: u32 = 4;
