//! What a run leaves under `results/<pipeline>/`: prepared.json,
//! trajectory.csv, run.json, report.json and moduli.csv (with probes), the
//! figures (SVG and PNG) and a copy of every log it used.

use super::{RunOutput, Runner};
use crate::report::{Band, LineFigure, Series};
use crate::stages::assemble::StateTensor;
use crate::stages::evaluate::Report;
use crate::stages::shear::TrajectoryRow;
use anyhow::{Context, Result};
use plotters::chart::SeriesLabelPosition;
use plotters::style::RGBColor;
use std::path::Path;

const BLACK: RGBColor = RGBColor(0, 0, 0);
const MAGENTA: RGBColor = RGBColor(200, 0, 200);
const BLUE: RGBColor = RGBColor(0, 0, 220);
const RED: RGBColor = RGBColor(200, 30, 30);
const GREY: RGBColor = RGBColor(128, 128, 128);
const GREEN: RGBColor = RGBColor(0, 150, 0);
const ORANGE: RGBColor = RGBColor(230, 120, 0);

/// Write a file atomically (unique temporary name: two runs of one pipeline
/// may finish together).
pub(crate) fn write_file(dir: &Path, name: &str, bytes: &[u8]) -> Result<()> {
    let path = dir.join(name);
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// What a single run writes in its results folder and an ensemble's folder
/// does not hold (the ensemble writes its own figures 2-4 over them).
pub(crate) const SINGLE_RUN_ONLY: [&str; 11] = [
    "prepared.json",
    "trajectory.csv",
    "run.json",
    "report.json",
    "moduli.csv",
    "sweeps.csv",
    "figure_psi.svg",
    "figure_psi.png",
    "figure_onset_amplitude.svg",
    "figure_onset_amplitude.png",
    "logs",
];

/// Remove `names` under `dir` where present, saying so: results of a run of
/// another shape (one seed or an ensemble) under the same pipeline name,
/// which would otherwise sit beside the new ones and be read as theirs.
pub(crate) fn remove_stale(dir: &Path, names: &[&str]) -> Result<()> {
    let mut removed = Vec::new();
    for name in names {
        let path = dir.join(name);
        let gone = if path.is_dir() {
            std::fs::remove_dir_all(&path)
        } else if path.exists() {
            std::fs::remove_file(&path)
        } else {
            continue;
        };
        gone.with_context(|| format!("removing the stale {}", path.display()))?;
        removed.push(*name);
    }
    if !removed.is_empty() {
        eprintln!(
            "removed from {} what an earlier run of another shape left: {}",
            dir.display(),
            removed.join(", ")
        );
    }
    Ok(())
}

pub fn write(runner: &Runner, out: &RunOutput) -> Result<()> {
    let dir = &runner.results;
    // an ensemble's results, from an earlier run with prepare.seeds
    remove_stale(dir, &["ensemble.json", "seeds"])?;
    std::fs::create_dir_all(dir.join("logs"))
        .with_context(|| format!("creating {}", dir.display()))?;
    write_file(
        dir,
        "prepared.json",
        &serde_json::to_vec_pretty(&out.prepared.report)?,
    )?;
    let mut csv = String::from(TrajectoryRow::CSV_HEADER);
    csv.push('\n');
    for r in &out.rows {
        csv.push_str(&r.csv());
        csv.push('\n');
    }
    write_file(dir, "trajectory.csv", csv.as_bytes())?;
    write_file(dir, "run.json", &serde_json::to_vec_pretty(&out.record)?)?;
    for t in &out.record.tasks {
        if let Some(log) = &t.log {
            let from = runner.store.log_path(log);
            let to = dir.join("logs").join(log);
            // logs are immutable once named by their task's hash; a copy
            // goes to a temporary name first and is renamed into place, so a
            // killed copy never leaves a partial log under the real name
            if from.exists() && !to.exists() {
                let tmp = dir
                    .join("logs")
                    .join(format!(".{log}.{}.partial", std::process::id()));
                std::fs::copy(&from, &tmp)
                    .and_then(|_| std::fs::rename(&tmp, &to))
                    .with_context(|| format!("copying {} to {}", from.display(), to.display()))?;
            }
        }
    }
    figure2(&out.rows, &dir.join("figure2"))?;
    // the fields' files of an earlier run go first: a frame no longer
    // planned, or fields turned off, must not leave files read as this run's
    super::band::remove_outputs(dir)?;
    if let Some(band) = &out.band {
        super::band::write(
            dir,
            &out.frames,
            band,
            &runner.spec.fields,
            &runner.spec.states.snapshots,
        )?;
    }
    if let Some(report) = &out.report {
        // the band observed in the strain fields beside the prediction,
        // after the report's own keys in their order
        #[derive(serde::Serialize)]
        struct ReportFile<'a> {
            #[serde(flatten)]
            report: &'a Report,
            #[serde(skip_serializing_if = "Option::is_none")]
            band: Option<&'a super::band::BandReport>,
        }
        let file = ReportFile {
            report,
            band: out.band.as_ref(),
        };
        write_file(dir, "report.json", &serde_json::to_vec_pretty(&file)?)?;
        write_file(dir, "moduli.csv", moduli_csv(report).as_bytes())?;
        write_file(dir, "sweeps.csv", sweeps_csv(&out.tensors).as_bytes())?;
        // the snapshot nearest analysis.figure3_state: the state whose sweep
        // is full under probe.sweep = "figures"
        let wanted =
            super::plan::figure3_target(&runner.spec).unwrap_or(runner.spec.analysis.figure3_state);
        if let Some((g, tensor)) = out
            .tensors
            .iter()
            .min_by(|a, b| (a.0 - wanted).abs().total_cmp(&(b.0 - wanted).abs()))
        {
            figure3(tensor, *g, &dir.join("figure3"))?;
        }
        figure4(report, &dir.join("figure4"))?;
        figure_psi(report, &dir.join("figure_psi"))?;
        figure_onset_amplitude(report, &dir.join("figure_onset_amplitude"))?;
    }
    Ok(())
}

/// One row per state and component: both plateaus and the used value (Pa).
fn moduli_csv(report: &Report) -> String {
    let mut s = String::from("gamma_over_delta0,component,sign,elastic_pa,inelastic_pa,used_pa\n");
    let cell = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:e}"));
    for st in &report.states {
        for (sign, map) in [("forward", &st.moduli), ("reverse", &st.moduli_reverse)] {
            for (c, m) in map {
                s.push_str(&format!(
                    "{},{c},{sign},{},{},{}\n",
                    st.gamma_over_delta0,
                    cell(m.elastic),
                    cell(m.inelastic),
                    cell(m.used)
                ));
            }
        }
    }
    s
}

/// Every point of every sweep (Figure 3's data for all components).
fn sweeps_csv(tensors: &[(f64, StateTensor)]) -> String {
    let mut s = String::from(
        "state_gamma_over_delta0,component,sign,amplitude,modulus_pa,converged,probe\n",
    );
    for (g, t) in tensors {
        for sw in &t.sweeps {
            let mut rows: Vec<(bool, &crate::stages::assemble::SweepPoint)> = sw
                .points
                .iter()
                .map(|p| (true, p))
                .chain(sw.excluded.iter().map(|p| (false, p)))
                .collect();
            rows.sort_by(|a, b| a.1.amplitude.total_cmp(&b.1.amplitude));
            for (converged, p) in rows {
                s.push_str(&format!(
                    "{g},{},{:?},{:e},{:e},{converged},{}\n",
                    sw.component, sw.sign, p.amplitude, p.value, p.probe
                ));
            }
        }
    }
    s
}

fn figure2(rows: &[TrajectoryRow], stem: &Path) -> Result<()> {
    let pts = |f: fn(&TrajectoryRow) -> f64| -> Vec<(f64, f64)> {
        std::iter::once((0.0, 0.0))
            .chain(rows.iter().map(|r| (r.gamma_over_delta0, f(r))))
            .collect()
    };
    let line = |name, color, points| Series {
        name,
        color,
        points,
        markers: false,
    };
    LineFigure {
        title: "Triaxial compression at constant pressure",
        x_label: "gamma / Delta0",
        y_label: "stress / p0",
        series: vec![
            line("q/p0", BLACK, pts(|r| r.q_over_p0)),
            line("qN/p0", MAGENTA, pts(|r| r.qn_over_p0)),
            line("qT/p0", BLUE, pts(|r| r.qt_over_p0)),
        ],
        bands: vec![],
        areas: vec![],
        legend: SeriesLabelPosition::LowerRight,
    }
    .write(stem)
}

/// Paper Fig. 3: A1111 against probe amplitude, both plateaus shaded.
fn figure3(tensor: &StateTensor, g: f64, stem: &Path) -> Result<()> {
    let Some(sweep) = tensor.forward("A1111") else {
        return Ok(());
    };
    let pts = sweep
        .points
        .iter()
        .map(|p| (p.amplitude.log10(), p.value / 1e6))
        .collect();
    let mut bands = Vec::new();
    for (name, color, p) in [
        ("elastic plateau", GREEN, &sweep.plateaus.elastic),
        ("inelastic plateau", ORANGE, &sweep.plateaus.inelastic),
    ] {
        if let Some(p) = p {
            bands.push(Band {
                name,
                color,
                x0: p.first_amplitude.log10(),
                x1: p.last_amplitude.log10(),
            });
        }
    }
    let title = format!("A1111 against probe amplitude at gamma/Delta0 = {g:.2}");
    LineFigure {
        title: &title,
        x_label: "log10 probe amplitude",
        y_label: "A1111 (MPa)",
        series: vec![Series {
            name: "A1111 (forward)",
            color: BLACK,
            points: pts,
            markers: true,
        }],
        bands,
        areas: vec![],
        legend: SeriesLabelPosition::UpperRight,
    }
    .write(stem)
}

/// Paper Fig. 4: D / Gs^4 against gamma/Delta0, the sign change shaded.
fn figure4(report: &Report, stem: &Path) -> Result<()> {
    let pts: Vec<(f64, f64)> = report
        .states
        .iter()
        .filter_map(|s| s.discriminant_over_gs4.map(|d| (s.gamma_over_delta0, d)))
        .collect();
    // the onset's bracket: the last state without a band and the first
    // with one (from the roots of P, not the sign of D)
    let bands = report
        .onset_bracket
        .map(|[x0, x1]| Band {
            name: "onset (a band first possible)",
            color: GREY,
            x0,
            x1,
        })
        .into_iter()
        .collect();
    LineFigure {
        title: "Discriminant of the acoustic tensor",
        x_label: "gamma / Delta0",
        y_label: "(T2^2 - 4 T1 T3) / Gs^4",
        series: vec![
            Series {
                name: "D / Gs^4",
                color: BLACK,
                points: pts.clone(),
                markers: true,
            },
            Series {
                name: "0",
                color: GREY,
                points: pts.iter().map(|p| (p.0, 0.0)).collect(),
                markers: false,
            },
        ],
        bands,
        areas: vec![],
        legend: SeriesLabelPosition::LowerRight,
    }
    .write(stem)
}

/// The critical normal's angle psi (where P(cos^2 psi) is smallest; at
/// onset the double root) against gamma/Delta0.
fn figure_psi(report: &Report, stem: &Path) -> Result<()> {
    let pts = report
        .states
        .iter()
        .filter_map(|s| s.psi_deg.map(|p| (s.gamma_over_delta0, p)))
        .collect();
    LineFigure {
        title: "Angle between band normal and compression axis",
        x_label: "gamma / Delta0",
        y_label: "psi (degrees)",
        series: vec![Series {
            name: "psi of the critical normal",
            color: BLUE,
            points: pts,
            markers: true,
        }],
        bands: vec![],
        areas: vec![],
        legend: SeriesLabelPosition::LowerRight,
    }
    .write(stem)
}

/// The onset read with every state's tensor at one probe amplitude,
/// against that amplitude (the window around the paper's 5e-5), with the
/// states that bracket it.
fn figure_onset_amplitude(report: &Report, stem: &Path) -> Result<()> {
    let found: Vec<_> = report
        .onset_vs_reference_amplitude
        .iter()
        .filter_map(|o| {
            Some((
                o.amplitude.log10(),
                o.onset_gamma_over_delta0?,
                o.onset_bracket?,
            ))
        })
        .collect();
    LineFigure {
        title: "Onset of localization against the probe amplitude read",
        x_label: "log10 of the probe amplitude",
        y_label: "gamma / Delta0 at onset",
        series: vec![
            Series {
                name: "onset (interpolated)",
                color: BLACK,
                points: found.iter().map(|&(a, g, _)| (a, g)).collect(),
                markers: true,
            },
            Series {
                name: "last state without a band",
                color: BLUE,
                points: found.iter().map(|&(a, _, b)| (a, b[0])).collect(),
                markers: true,
            },
            Series {
                name: "first state with a band",
                color: RED,
                points: found.iter().map(|&(a, _, b)| (a, b[1])).collect(),
                markers: true,
            },
        ],
        bands: vec![],
        areas: vec![],
        legend: SeriesLabelPosition::UpperRight,
    }
    .write(stem)
}
