//! VTK XML files of the field frames, for ParaView: the particles as a
//! `.vtu` (one vertex cell per sphere, with its radius, velocity, spin,
//! contact count, local strains and D2min), the contact network as a `.vtp`
//! (one line per contact, from x_i along the branch vector, so that a line
//! never crosses the periodic cell, with its forces and sliding flag), and
//! `.pvd` series over gamma/Delta0.
//!
//! Arrays are inline binary (base64 of a UInt64 byte count and the
//! little-endian values), the layout VTK's own writer uses for uncompressed
//! data; every reader of the VTK XML formats (VTK, ParaView, meshio) reads it.

use crate::stages::fields::FieldFrame;
use base64::Engine;
use nalgebra::Vector3;
use std::fmt::Write;

/// One data array: its name, its components and its values.
enum Array<'a> {
    F64 {
        name: &'a str,
        components: usize,
        values: Vec<f64>,
    },
    I64 {
        name: &'a str,
        values: Vec<i64>,
    },
    U8 {
        name: &'a str,
        values: Vec<u8>,
    },
}

impl Array<'_> {
    fn write(&self, out: &mut String) {
        let (kind, name, components, bytes) = match self {
            Array::F64 {
                name,
                components,
                values,
            } => (
                "Float64",
                *name,
                *components,
                values.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ),
            Array::I64 { name, values } => (
                "Int64",
                *name,
                1,
                values.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ),
            Array::U8 { name, values } => ("UInt8", *name, 1, values.clone()),
        };
        let mut block = (bytes.len() as u64).to_le_bytes().to_vec();
        block.extend_from_slice(&bytes);
        let name = if name.is_empty() {
            String::new()
        } else {
            format!(" Name=\"{name}\"")
        };
        let _ = writeln!(
            out,
            "<DataArray type=\"{kind}\"{name} NumberOfComponents=\"{components}\" format=\"binary\">{}</DataArray>",
            base64::engine::general_purpose::STANDARD.encode(block)
        );
    }
}

fn vectors(v: impl Iterator<Item = Vector3<f64>>) -> Vec<f64> {
    v.flat_map(|x| [x.x, x.y, x.z]).collect()
}

const HEADER: &str = "<?xml version=\"1.0\"?>\n";

/// The frame's scalars every file carries as FieldData: where it is along
/// the loading, and its cell.
fn field_data(frame: &FieldFrame, out: &mut String) {
    out.push_str("<FieldData>\n");
    for (name, v) in [
        ("gamma_over_delta0", vec![frame.gamma_over_delta0]),
        (
            "window_end_gamma_over_delta0",
            vec![frame.window.end_gamma_over_delta0],
        ),
        ("q_over_p0", vec![frame.q_over_p0]),
        (
            "cell_matrix",
            frame.cell.transpose().iter().copied().collect(),
        ),
    ] {
        let _ = writeln!(
            out,
            "<DataArray type=\"Float64\" Name=\"{name}\" NumberOfTuples=\"1\" NumberOfComponents=\"{}\" format=\"ascii\">{}</DataArray>",
            v.len(),
            v.iter()
                .map(|x| format!("{x:e}"))
                .collect::<Vec<_>>()
                .join(" ")
        );
    }
    out.push_str("</FieldData>\n");
}

/// The names of the `.vtu` point arrays, in the order they are written.
pub const PARTICLE_ARRAYS: [&str; 12] = [
    "radius",
    "velocity",
    "spin",
    "contacts",
    "shear_strain",
    "volumetric_strain",
    "d2min",
    "neighbours",
    "step_shear_strain",
    "step_volumetric_strain",
    "step_d2min",
    "shear_strain_over_mean",
];

/// The particles of `frame` as a VTK UnstructuredGrid (`.vtu`).
pub fn particles_vtu(frame: &FieldFrame) -> String {
    let p = &frame.particles;
    let n = p.scaled.len();
    let w = &frame.window.strains;
    let s = &frame.step.strains;
    let mean = frame.window.mean(|l| l.shear);
    let f = |name, values: Vec<f64>| Array::F64 {
        name,
        components: 1,
        values,
    };
    let arrays = [
        f("radius", p.radius.clone()),
        Array::F64 {
            name: "velocity",
            components: 3,
            values: vectors(p.velocity.iter().copied()),
        },
        Array::F64 {
            name: "spin",
            components: 3,
            values: vectors(p.spin.iter().copied()),
        },
        Array::I64 {
            name: "contacts",
            values: p.contacts.iter().map(|&c| c as i64).collect(),
        },
        f("shear_strain", w.iter().map(|l| l.shear).collect()),
        f(
            "volumetric_strain",
            w.iter().map(|l| l.volumetric).collect(),
        ),
        f("d2min", w.iter().map(|l| l.d2min).collect()),
        Array::I64 {
            name: "neighbours",
            values: w.iter().map(|l| l.neighbours as i64).collect(),
        },
        f("step_shear_strain", s.iter().map(|l| l.shear).collect()),
        f(
            "step_volumetric_strain",
            s.iter().map(|l| l.volumetric).collect(),
        ),
        f("step_d2min", s.iter().map(|l| l.d2min).collect()),
        f(
            "shear_strain_over_mean",
            w.iter()
                .map(|l| if mean > 0.0 { l.shear / mean } else { 0.0 })
                .collect(),
        ),
    ];
    let mut out = String::from(HEADER);
    out.push_str("<VTKFile type=\"UnstructuredGrid\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">\n<UnstructuredGrid>\n");
    field_data(frame, &mut out);
    let _ = writeln!(
        out,
        "<Piece NumberOfPoints=\"{n}\" NumberOfCells=\"{n}\">\n<PointData Scalars=\"shear_strain\" Vectors=\"velocity\">"
    );
    for a in &arrays {
        a.write(&mut out);
    }
    out.push_str("</PointData>\n<Points>\n");
    Array::F64 {
        name: "",
        components: 3,
        values: vectors(frame.positions().into_iter()),
    }
    .write(&mut out);
    out.push_str("</Points>\n<Cells>\n");
    Array::I64 {
        name: "connectivity",
        values: (0..n as i64).collect(),
    }
    .write(&mut out);
    Array::I64 {
        name: "offsets",
        values: (1..=n as i64).collect(),
    }
    .write(&mut out);
    // 1: VTK_VERTEX
    Array::U8 {
        name: "types",
        values: vec![1; n],
    }
    .write(&mut out);
    out.push_str("</Cells>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>\n");
    out
}

/// The names of the `.vtp` cell arrays, in the order they are written.
pub const CONTACT_ARRAYS: [&str; 6] = [
    "normal_force",
    "tangential_force",
    "tangential_force_magnitude",
    "sliding",
    "particle_i",
    "particle_j",
];

/// The contact network of `frame` as VTK PolyData (`.vtp`): contact k is
/// line k, from point 2k (x_i) to point 2k+1 (x_i + branch).
pub fn contacts_vtp(frame: &FieldFrame) -> String {
    let c = &frame.contact_list;
    let m = c.len();
    let x = frame.positions();
    let points = vectors(c.iter().flat_map(|c| {
        let xi = x[c.i as usize];
        [xi, xi + c.branch]
    }));
    let arrays = [
        Array::F64 {
            name: "normal_force",
            components: 1,
            values: c.iter().map(|c| c.normal_force).collect(),
        },
        Array::F64 {
            name: "tangential_force",
            components: 3,
            values: vectors(c.iter().map(|c| c.tangential_force)),
        },
        Array::F64 {
            name: "tangential_force_magnitude",
            components: 1,
            values: c.iter().map(|c| c.tangential_force.norm()).collect(),
        },
        Array::U8 {
            name: "sliding",
            values: c.iter().map(|c| c.sliding as u8).collect(),
        },
        Array::I64 {
            name: "particle_i",
            values: c.iter().map(|c| c.i as i64).collect(),
        },
        Array::I64 {
            name: "particle_j",
            values: c.iter().map(|c| c.j as i64).collect(),
        },
    ];
    let mut out = String::from(HEADER);
    out.push_str("<VTKFile type=\"PolyData\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">\n<PolyData>\n");
    field_data(frame, &mut out);
    let _ = writeln!(
        out,
        "<Piece NumberOfPoints=\"{}\" NumberOfVerts=\"0\" NumberOfLines=\"{m}\" NumberOfStrips=\"0\" NumberOfPolys=\"0\">\n<CellData Scalars=\"normal_force\">",
        2 * m
    );
    for a in &arrays {
        a.write(&mut out);
    }
    out.push_str("</CellData>\n<Points>\n");
    Array::F64 {
        name: "",
        components: 3,
        values: points,
    }
    .write(&mut out);
    out.push_str("</Points>\n<Lines>\n");
    Array::I64 {
        name: "connectivity",
        values: (0..2 * m as i64).collect(),
    }
    .write(&mut out);
    Array::I64 {
        name: "offsets",
        values: (1..=m as i64).map(|k| 2 * k).collect(),
    }
    .write(&mut out);
    out.push_str("</Lines>\n</Piece>\n</PolyData>\n</VTKFile>\n");
    out
}

/// A `.pvd` series: each (gamma/Delta0, file name) as one time step.
pub fn series_pvd(files: &[(f64, String)]) -> String {
    let mut out = String::from(HEADER);
    out.push_str(
        "<VTKFile type=\"Collection\" version=\"1.0\" byte_order=\"LittleEndian\">\n<Collection>\n",
    );
    for (g, file) in files {
        let _ = writeln!(
            out,
            "<DataSet timestep=\"{g}\" group=\"\" part=\"0\" file=\"{file}\"/>"
        );
    }
    out.push_str("</Collection>\n</VTKFile>\n");
    out
}
