//! shearband: where and when a granular packing localizes into a shear band,
//! from DEM simulations of Hertz–Mindlin spheres in a periodic cell.
//!
//! Conventions (SPEC section 2): SI units; axis 1 is the compression axis;
//! tension positive for stress and strain; p = -tr(sigma)/3;
//! q = (sigma22 + sigma33)/2 - sigma11; gamma = (eps22 + eps33)/4 - eps11/2.

pub mod analysis;
pub mod bench;
pub mod log;
pub mod physics;
pub mod pipeline;
pub mod report;
pub mod stages;
pub mod store;
