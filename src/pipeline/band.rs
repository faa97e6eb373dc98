//! The band observed in the field frames against the one the acoustic
//! tensor predicts (report.json's `band`, and the summary's last lines),
//! and what the frames leave under `results/<name>/`: `fields.mcap` (every
//! frame in order, to scrub through the loading in Foxglove),
//! `fields.csv`, `vtk/` (ParaView) and the strain maps and band figures.

use super::monitor::{field_sample, log_frame};
use super::results::write_file;
use crate::analysis::band::{ObservedBand, nearest_allowed, observed_onset};
use crate::log::{FieldSample, StageLog};
use crate::report::{Band, LineFigure, Series, strain_map, vtk};
use crate::stages::evaluate::Report;
use crate::stages::fields::{FieldFrame, FieldsParams};
use anyhow::{Context, Result};
use plotters::chart::SeriesLabelPosition;
use plotters::style::RGBColor;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// report.json's `band`: the frames' measures, the observed onset and
/// angle, and the predicted ones beside them.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BandReport {
    /// The observed onset's criterion, in words, and its band contrast.
    pub criterion: String,
    pub criterion_contrast: f64,
    /// The window (gamma/Delta0) and the neighbourhood (mean diameters).
    pub window: f64,
    pub cutoff_diameters: f64,
    pub frames: Vec<FieldSample>,
    /// The first frame whose band contrast reaches the criterion's.
    pub observed: Option<ObservedBand>,
    /// The acoustic tensor's onset, its bracket and psi at onset
    /// (report.json's own), when the pipeline probed.
    pub predicted_onset_gamma_over_delta0: Option<f64>,
    pub predicted_onset_bracket: Option<[f64; 2]>,
    pub predicted_psi_deg: Option<f64>,
    /// The angle nearest the predicted psi that the cell admits (at the
    /// observed frame, or the last), with its mode: the nearest the
    /// observation could come.
    pub allowed_psi_nearest_prediction_deg: Option<f64>,
    pub allowed_mode_nearest_prediction: Option<[i32; 3]>,
    /// observed - predicted.
    pub onset_difference: Option<f64>,
    pub psi_difference_deg: Option<f64>,
    /// The largest band contrast of any frame and where.
    pub max_contrast: f64,
    pub max_contrast_gamma_over_delta0: f64,
}

/// The band report of `frames` (by gamma/Delta0) against `report`.
pub fn band_report(
    frames: &[FieldFrame],
    report: Option<&Report>,
    params: &FieldsParams,
) -> BandReport {
    let samples: Vec<FieldSample> = frames.iter().map(field_sample).collect();
    let measures: Vec<_> = frames
        .iter()
        .map(|f| (f.gamma_over_delta0, f.window.band))
        .collect();
    let observed = observed_onset(&measures, params.band_contrast);
    let predicted_psi = report.and_then(|r| r.psi_deg);
    let predicted = report.and_then(|r| r.onset_gamma_over_delta0);
    let reference_frame = observed
        .and_then(|o| {
            frames
                .iter()
                .find(|f| f.gamma_over_delta0 == o.gamma_over_delta0)
        })
        .or(frames.last());
    let allowed = predicted_psi
        .zip(reference_frame)
        .and_then(|(psi, f)| nearest_allowed(&f.cell, params.max_mode, psi));
    let (max_contrast, max_at) = measures
        .iter()
        .map(|(g, b)| (b.contrast, *g))
        .fold((0.0, 0.0), |a, b| if b.0 > a.0 { b } else { a });
    BandReport {
        criterion: format!(
            "the first frame whose band contrast (the amplitude of the window's shear strain along its dominant periodic mode, over its mean) reaches {}",
            params.band_contrast
        ),
        criterion_contrast: params.band_contrast,
        window: params.window,
        cutoff_diameters: params.cutoff,
        frames: samples,
        observed,
        predicted_onset_gamma_over_delta0: predicted,
        predicted_onset_bracket: report.and_then(|r| r.onset_bracket),
        predicted_psi_deg: predicted_psi,
        allowed_psi_nearest_prediction_deg: allowed.map(|a| a.1),
        allowed_mode_nearest_prediction: allowed.map(|a| a.0),
        onset_difference: observed
            .zip(predicted)
            .map(|(o, p)| o.gamma_over_delta0 - p),
        psi_difference_deg: observed.zip(predicted_psi).map(|(o, p)| o.psi_deg - p),
        max_contrast,
        max_contrast_gamma_over_delta0: max_at,
    }
}

impl BandReport {
    /// The summary's lines.
    pub fn summary(&self) -> String {
        let opt = |v: Option<f64>, d: usize| v.map_or("-".to_string(), |v| format!("{v:.d$}"));
        let predicted = format!(
            "predicted: onset gamma/Delta0 = {}{}, psi = {} deg (nearest angle the cell admits: {} deg)",
            opt(self.predicted_onset_gamma_over_delta0, 3),
            self.predicted_onset_bracket
                .map_or(String::new(), |[a, b]| format!(" in [{a:.3}, {b:.3}]")),
            opt(self.predicted_psi_deg, 1),
            opt(self.allowed_psi_nearest_prediction_deg, 1),
        );
        match &self.observed {
            Some(o) => format!(
                "band observed in the strain fields: from gamma/Delta0 = {:.3}{} (band contrast {:.3} >= the criterion's), psi = {:.1} deg (mode {:?}); {predicted}\n",
                o.gamma_over_delta0,
                o.bracket[0].map_or(" (the first frame)".to_string(), |b| format!(
                    ", after {b:.3}"
                )),
                o.contrast,
                o.psi_deg,
                o.mode
            ),
            None => format!(
                "no band in the strain fields up to gamma/Delta0 = {} (largest band contrast {:.3} at {:.3}, below the criterion's); {predicted}\n",
                opt(self.frames.last().map(|f| f.gamma_over_delta0), 3),
                self.max_contrast,
                self.max_contrast_gamma_over_delta0
            ),
        }
    }
}

/// Remove what [`write`] leaves under `dir`, where present.
pub fn remove_outputs(dir: &Path) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let ours = name == "fields.mcap"
            || name == "fields.csv"
            || name.starts_with("strain_map_")
            || name.starts_with("figure_band");
        let path = entry.path();
        if name == "vtk" && path.is_dir() {
            std::fs::remove_dir_all(&path)
                .with_context(|| format!("removing {}", path.display()))?;
        } else if ours {
            std::fs::remove_file(&path).with_context(|| format!("removing {}", path.display()))?;
        }
    }
    Ok(())
}

/// The stem of frame files: `<what>_<gamma/Delta0 to 3 decimals>`.
fn stem(what: &str, g: f64) -> String {
    format!("{what}_{}", super::plan::state_label(g))
}

/// Write the frames' files under `dir`: fields.mcap, fields.csv, vtk/ (when
/// `params.vtk`), the strain maps and the band figures.
pub fn write(
    dir: &Path,
    frames: &[FieldFrame],
    band: &BandReport,
    params: &FieldsParams,
    snapshots: &[f64],
) -> Result<()> {
    // every frame in one log, on the frames' clock (1 s per gamma/Delta0)
    let path = dir.join("fields.mcap");
    let temp = dir.join(format!(".fields.mcap.{}.tmp", std::process::id()));
    let mut log = StageLog::create(&path, &temp)?;
    for f in frames {
        log_frame(&mut log, f)?;
    }
    log.finish()?;
    let mut csv = String::from(
        "gamma_over_delta0,window_end_gamma_over_delta0,q_over_p0,mean_shear_strain,mean_d2min,localization_index,band_contrast,band_m1,band_m2,band_m3,band_psi_deg,step_localization_index,step_band_contrast,step_band_psi_deg\n",
    );
    for s in &band.frames {
        csv.push_str(&format!(
            "{:.6},{:.6},{:.6},{:e},{:e},{:.4},{:.5},{},{},{},{:.2},{:.4},{:.5},{:.2}\n",
            s.gamma_over_delta0,
            s.window_end_gamma_over_delta0,
            s.q_over_p0,
            s.mean_shear_strain,
            s.mean_d2min,
            s.localization_index,
            s.band_contrast,
            s.band_mode[0],
            s.band_mode[1],
            s.band_mode[2],
            s.band_psi_deg,
            s.step_localization_index,
            s.step_band_contrast,
            s.step_band_psi_deg
        ));
    }
    write_file(dir, "fields.csv", csv.as_bytes())?;
    if params.vtk {
        let vtk_dir = dir.join("vtk");
        std::fs::create_dir_all(&vtk_dir)
            .with_context(|| format!("creating {}", vtk_dir.display()))?;
        let (mut particles, mut contacts) = (Vec::new(), Vec::new());
        for f in frames {
            let g = f.gamma_over_delta0;
            let p = format!("{}.vtu", stem("particles", f.target));
            let c = format!("{}.vtp", stem("contacts", f.target));
            write_file(&vtk_dir, &p, vtk::particles_vtu(f).as_bytes())?;
            write_file(&vtk_dir, &c, vtk::contacts_vtp(f).as_bytes())?;
            particles.push((g, p));
            contacts.push((g, c));
        }
        write_file(
            &vtk_dir,
            "particles.pvd",
            vtk::series_pvd(&particles).as_bytes(),
        )?;
        write_file(
            &vtk_dir,
            "contacts.pvd",
            vtk::series_pvd(&contacts).as_bytes(),
        )?;
    }
    // the maps: the frame nearest each asked strain (every frozen state's
    // by default)
    let wanted = if params.maps.is_empty() {
        snapshots
    } else {
        &params.maps[..]
    };
    let mut drawn = Vec::new();
    for &g in wanted {
        let Some(f) = frames
            .iter()
            .min_by(|a, b| (a.target - g).abs().total_cmp(&(b.target - g).abs()))
        else {
            continue;
        };
        if drawn.contains(&f.target) {
            continue;
        }
        drawn.push(f.target);
        strain_map::write(
            f,
            params.slice * f.mean_diameter(),
            &dir.join(stem("strain_map", f.target)),
        )?;
    }
    figure_band(band, &dir.join("figure_band"))?;
    figure_band_psi(band, &dir.join("figure_band_psi"))?;
    Ok(())
}

/// The band mode's angle psi at every frame (of the window's strain, and
/// of the next step's alone), with the predicted psi at onset as a line.
fn figure_band_psi(band: &BandReport, stem: &Path) -> Result<()> {
    let g = |s: &FieldSample| s.gamma_over_delta0;
    let mut series = vec![
        Series {
            name: "psi of the band mode (window)",
            color: BLUE,
            points: band.frames.iter().map(|s| (g(s), s.band_psi_deg)).collect(),
            markers: true,
        },
        Series {
            name: "psi of the band mode (next step)",
            color: GREY,
            points: band
                .frames
                .iter()
                .map(|s| (g(s), s.step_band_psi_deg))
                .collect(),
            markers: true,
        },
    ];
    let (g0, g1) = band
        .frames
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), s| {
            (a.min(g(s)), b.max(g(s)))
        });
    if let (Some(psi), true) = (band.predicted_psi_deg, g0.is_finite()) {
        series.push(Series {
            name: "predicted psi at onset (acoustic tensor)",
            color: RED,
            points: vec![(g0, psi), (g1, psi)],
            markers: false,
        });
    }
    LineFigure {
        title: "Angle between the band normal and the compression axis",
        x_label: "gamma / Delta0",
        y_label: "psi (degrees)",
        series,
        bands: vec![],
        areas: vec![],
        legend: SeriesLabelPosition::LowerRight,
    }
    .write(stem)
}

const BLUE: RGBColor = RGBColor(0, 0, 220);
const RED: RGBColor = RGBColor(200, 30, 30);
const GREY: RGBColor = RGBColor(128, 128, 128);

/// The band contrast and the localization index / 10 along the loading,
/// the criterion's level, and the predicted onset's bracket shaded.
fn figure_band(band: &BandReport, stem: &Path) -> Result<()> {
    let g = |s: &FieldSample| s.gamma_over_delta0;
    let contrast = band
        .frames
        .iter()
        .map(|s| (g(s), s.band_contrast))
        .collect();
    let index = band
        .frames
        .iter()
        .map(|s| (g(s), s.localization_index / 10.0))
        .collect();
    let (g0, g1) = band
        .frames
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), s| {
            (a.min(g(s)), b.max(g(s)))
        });
    let threshold = band.criterion_contrast;
    let mut series = vec![
        Series {
            name: "band contrast (window's shear strain)",
            color: BLUE,
            points: contrast,
            markers: true,
        },
        Series {
            name: "localization index / 10",
            color: RED,
            points: index,
            markers: true,
        },
    ];
    if g0.is_finite() && threshold.is_finite() {
        series.push(Series {
            name: "criterion of the observed onset",
            color: GREY,
            points: vec![(g0, threshold), (g1, threshold)],
            markers: false,
        });
    }
    let bands = band
        .predicted_onset_bracket
        .map(|[a, b]| Band {
            name: "predicted onset (bracket)",
            color: RGBColor(230, 120, 0),
            x0: a,
            x1: b.max(a + 1e-3),
        })
        .into_iter()
        .collect();
    LineFigure {
        title: "The band in the strain fields",
        x_label: "gamma / Delta0",
        y_label: "band contrast, localization index / 10",
        series,
        bands,
        areas: vec![],
        legend: SeriesLabelPosition::UpperLeft,
    }
    .write(stem)
}
