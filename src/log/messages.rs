//! The messages a stage log carries, and their JSON shape on the wire.
//!
//! The public types are what the pipeline fills in; the private `Wire*` types
//! mirror Foxglove's published schemas field for field, so that serde writes
//! exactly the JSON those schemas describe (field order is fixed by the struct
//! declarations, which keeps the bytes deterministic).

use serde::{Deserialize, Serialize};

/// One sample of a stage's time series, as plotted in Foxglove.
///
/// Named scalar fields rather than arrays: Foxglove's Plot panel addresses
/// fields by name (`/series.gamma`), not positions in an array of arrays.
/// `None` marks a quantity that does not apply at this stage (no reference
/// state or Delta0 yet, no friction); it is left out of the JSON, never written as `null`, because
/// Foxglove rejects a schema field typed `["number", "null"]` (see
/// `data-schema/shearband.StageSample.json`). Missing fields read back as `None`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StageSample {
    /// Pipeline stage that wrote the sample.
    pub stage: String,
    /// Step count within the stage.
    pub step: u64,
    /// Deviatoric strain (eps22 + eps33)/4 - eps11/2, positive in compression;
    /// `None` before a reference state exists (preparation).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gamma: Option<f64>,
    /// gamma / Delta0; `None` until Delta0 is known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gamma_over_delta0: Option<f64>,
    /// Volumetric strain tr(eps), tension positive.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eps_v: Option<f64>,
    /// Mean pressure p = -tr(sigma)/3, Pa.
    pub pressure: f64,
    /// Deviatoric stress q over the target pressure p0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_over_p0: Option<f64>,
    /// Normal-force part of q over p0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub qn_over_p0: Option<f64>,
    /// Tangential-force part of q over p0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub qt_over_p0: Option<f64>,
    /// Mean pressure over p0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p_over_p0: Option<f64>,
    /// Solid fraction.
    pub phi: f64,
    /// Coordination number (mean contacts per particle).
    pub z: f64,
    /// Kinetic energy, J.
    pub kinetic_energy: f64,
    /// Unbalanced force ratio: mean |net force| / mean |contact force|.
    pub unbalanced: f64,
    /// Relaxation iterations spent to reach this sample.
    pub relax_iterations: u64,
    /// Fraction of contacts at the Coulomb limit; `None` when frictionless.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sliding_fraction: Option<f64>,
}

impl StageSample {
    /// The first field whose value JSON cannot carry (NaN or infinite), if any.
    ///
    /// serde_json would silently write such a value as `null`, which the
    /// schema rejects and a plot would show as a gap: better to refuse it.
    pub fn first_non_finite(&self) -> Option<&'static str> {
        let required = [
            ("pressure", self.pressure),
            ("phi", self.phi),
            ("z", self.z),
            ("kinetic_energy", self.kinetic_energy),
            ("unbalanced", self.unbalanced),
        ];
        let optional = [
            ("gamma", self.gamma),
            ("gamma_over_delta0", self.gamma_over_delta0),
            ("eps_v", self.eps_v),
            ("q_over_p0", self.q_over_p0),
            ("qn_over_p0", self.qn_over_p0),
            ("qt_over_p0", self.qt_over_p0),
            ("p_over_p0", self.p_over_p0),
            ("sliding_fraction", self.sliding_fraction),
        ];
        required
            .into_iter()
            .chain(optional.into_iter().filter_map(|(n, v)| v.map(|v| (n, v))))
            .find(|(_, v)| !v.is_finite())
            .map(|(n, _)| n)
    }
}

/// The summary of one field frame (`/fields`): where it is along the
/// loading and how localized its incremental shear strain is
/// (`data-schema/shearband.FieldSample.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FieldSample {
    /// gamma/Delta0 of the frame's state, and at the end of its window.
    pub gamma_over_delta0: f64,
    pub window_end_gamma_over_delta0: f64,
    /// Deviatoric stress q over p0 at the frame's state.
    pub q_over_p0: f64,
    /// Mean shear invariant and mean D2min (m^2) of the window's strain.
    pub mean_shear_strain: f64,
    pub mean_d2min: f64,
    /// Localization index of the window's shear strain (1: homogeneous).
    pub localization_index: f64,
    /// Contrast of its band mode, the mode, its normal and its angle psi
    /// to the compression axis (degrees).
    pub band_contrast: f64,
    pub band_mode: [i32; 3],
    pub band_normal: [f64; 3],
    pub band_psi_deg: f64,
    /// The same three for the next shear step's strain alone.
    pub step_localization_index: f64,
    pub step_band_contrast: f64,
    pub step_band_psi_deg: f64,
}

impl FieldSample {
    /// The first number JSON cannot carry, if any.
    pub fn first_non_finite(&self) -> Option<&'static str> {
        [
            ("gamma_over_delta0", self.gamma_over_delta0),
            (
                "window_end_gamma_over_delta0",
                self.window_end_gamma_over_delta0,
            ),
            ("q_over_p0", self.q_over_p0),
            ("mean_shear_strain", self.mean_shear_strain),
            ("mean_d2min", self.mean_d2min),
            ("localization_index", self.localization_index),
            ("band_contrast", self.band_contrast),
            ("band_normal", self.band_normal.iter().sum()),
            ("band_psi_deg", self.band_psi_deg),
            ("step_localization_index", self.step_localization_index),
            ("step_band_contrast", self.step_band_contrast),
            ("step_band_psi_deg", self.step_band_psi_deg),
        ]
        .into_iter()
        .find(|(_, v)| !v.is_finite())
        .map(|(n, _)| n)
    }
}

/// Severity of an event, numbered as Foxglove's `foxglove.LogLevel`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[repr(u8)]
pub enum Level {
    Unknown = 0,
    Debug = 1,
    Info = 2,
    Warning = 3,
    Error = 4,
    Fatal = 5,
}

/// One particle to draw in the 3D panel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SphereMarker {
    /// Centre, m.
    pub x: f64,
    pub y: f64,
    pub z: f64,
    /// Diameter, m.
    pub diameter: f64,
    /// RGBA, each 0..1 (see [`color_by`]).
    pub color: [f64; 4],
}

/// Opaque blue-to-red ramp for colouring particles by a value in [min, max].
///
/// Values outside the range are clamped, so an outlier cannot produce a
/// colour the viewer would reject; NaN and an empty or inverted range give
/// the middle colour.
pub fn color_by(value: f64, min: f64, max: f64) -> [f64; 4] {
    let t = if max > min {
        let t = (value - min) / (max - min);
        if t.is_nan() { 0.5 } else { t.clamp(0.0, 1.0) }
    } else {
        0.5
    };
    // Blue (0, 0, 1) through purple to red (1, 0, 0); a little green in the
    // middle keeps mid values from going dark.
    let g = 0.3 * (1.0 - (2.0 * t - 1.0).abs());
    [t, g, 1.0 - t, 1.0]
}

/// Foxglove `time`: seconds and nanoseconds since the (simulation) epoch.
#[derive(Serialize)]
pub(crate) struct WireTime {
    sec: u64,
    nsec: u32,
}

impl WireTime {
    pub(crate) fn from_ns(ns: u64) -> Self {
        WireTime {
            sec: ns / 1_000_000_000,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// Foxglove `duration`.
#[derive(Serialize)]
struct WireDuration {
    sec: i64,
    nsec: u32,
}

/// `foxglove.Log`.
#[derive(Serialize)]
pub(crate) struct WireLog<'a> {
    pub(crate) timestamp: WireTime,
    pub(crate) level: u8,
    pub(crate) message: &'a str,
    pub(crate) name: &'a str,
    pub(crate) file: &'a str,
    pub(crate) line: u32,
}

#[derive(Serialize)]
struct WireVector3 {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Serialize)]
struct WireQuaternion {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(Serialize)]
struct WirePose {
    position: WireVector3,
    orientation: WireQuaternion,
}

#[derive(Serialize)]
struct WireColor {
    r: f64,
    g: f64,
    b: f64,
    a: f64,
}

/// `foxglove.SpherePrimitive`.
#[derive(Serialize)]
struct WireSphere {
    pose: WirePose,
    size: WireVector3,
    color: WireColor,
}

impl From<&SphereMarker> for WireSphere {
    fn from(s: &SphereMarker) -> Self {
        WireSphere {
            pose: WirePose {
                position: WireVector3 {
                    x: s.x,
                    y: s.y,
                    z: s.z,
                },
                orientation: WireQuaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 1.0,
                },
            },
            size: WireVector3 {
                x: s.diameter,
                y: s.diameter,
                z: s.diameter,
            },
            color: WireColor {
                r: s.color[0],
                g: s.color[1],
                b: s.color[2],
                a: s.color[3],
            },
        }
    }
}

/// Stands for the primitive kinds the packing never uses: always serialized
/// as `[]`, and uninhabited so that no element can be built by mistake.
#[derive(Serialize)]
enum Never {}

/// `foxglove.SceneEntity`, with spheres only.
#[derive(Serialize)]
struct WireEntity<'a> {
    timestamp: WireTime,
    frame_id: &'a str,
    id: &'a str,
    lifetime: WireDuration,
    frame_locked: bool,
    metadata: [Never; 0],
    arrows: [Never; 0],
    cubes: [Never; 0],
    spheres: Vec<WireSphere>,
    cylinders: [Never; 0],
    lines: [Never; 0],
    triangles: [Never; 0],
    texts: [Never; 0],
    models: [Never; 0],
}

/// `foxglove.SceneUpdate` replacing one entity.
#[derive(Serialize)]
pub(crate) struct WireSceneUpdate<'a> {
    deletions: [Never; 0],
    entities: [WireEntity<'a>; 1],
}

impl<'a> WireSceneUpdate<'a> {
    /// One entity `id` at `time_ns` in `frame_id`; lifetime 0 keeps it shown
    /// until the next update replaces it (same id).
    pub(crate) fn spheres(
        time_ns: u64,
        frame_id: &'a str,
        id: &'a str,
        spheres: &[SphereMarker],
    ) -> Self {
        WireSceneUpdate {
            deletions: [],
            entities: [WireEntity {
                timestamp: WireTime::from_ns(time_ns),
                frame_id,
                id,
                lifetime: WireDuration { sec: 0, nsec: 0 },
                frame_locked: false,
                metadata: [],
                arrows: [],
                cubes: [],
                spheres: spheres.iter().map(WireSphere::from).collect(),
                cylinders: [],
                lines: [],
                triangles: [],
                texts: [],
                models: [],
            }],
        }
    }
}

/// The first sphere with a coordinate, diameter or colour JSON cannot carry.
pub(crate) fn first_non_finite_sphere(spheres: &[SphereMarker]) -> Option<usize> {
    spheres.iter().position(|s| {
        ![s.x, s.y, s.z, s.diameter]
            .iter()
            .chain(s.color.iter())
            .all(|v| v.is_finite())
    })
}
