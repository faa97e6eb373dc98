//! shearband: where and when a granular packing localizes into a shear band,
//! from DEM simulations of Hertz–Mindlin spheres in a periodic cell.
//!
//! Conventions (SPEC section 2): SI units; axis 1 is the compression axis;
//! tension positive for stress and strain; p = -tr(sigma)/3;
//! q = (sigma22 + sigma33)/2 - sigma11; gamma = (eps22 + eps33)/4 - eps11/2.

// the engine and the analysis live in crates/ (no I/O there: the compiler
// keeps them from reaching the store, the logs or the pipeline)
pub use shearband_analysis as analysis;
pub use shearband_physics as physics;

pub mod bench;
pub mod log;
pub mod pipeline;
pub mod report;
pub mod stages;
pub mod store;
