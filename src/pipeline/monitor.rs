//! The observer the runner gives a stage: it writes the stage's MCAP log
//! (time series, events, 3D scenes of the packing) and shows progress, a bar
//! on a terminal and plain lines otherwise. It never changes results.

use crate::log::{self, FieldSample, SphereMarker, StageLog, StageSample, color_by};
use crate::physics::System;
use crate::stages::fields::FieldFrame;
use crate::stages::{Level, Monitor, Sample};
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::BTreeMap;
use std::io::IsTerminal;

/// Synthetic log clock: one millisecond per sample step, so that Foxglove's
/// timeline spreads the samples evenly.
const NS_PER_STEP: u64 = 1_000_000;

pub struct LogMonitor {
    log: Option<StageLog>,
    task: String,
    scene_every: u64,
    samples: u64,
    last_time: u64,
    error: Option<log::LogError>,
    bar: Option<ProgressBar>,
    last_line: f64,
}

impl LogMonitor {
    pub fn new(log: StageLog, task: &str, scene_every: u64) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = ProgressBar::new(1000);
            bar.set_style(
                ProgressStyle::with_template(
                    "{prefix:>14} [{bar:40}] {percent:>3}% {elapsed_precise} {msg}",
                )
                .expect("valid template")
                .progress_chars("=> "),
            );
            bar.set_prefix(task.to_string());
            bar
        });
        Self {
            bar,
            last_line: -1.0,
            ..Self::quiet(log, task, scene_every)
        }
    }

    /// A monitor that writes the log but shows no progress: for tasks run
    /// many at once (probes), whose progress the runner shows as a whole.
    pub fn quiet(log: StageLog, task: &str, scene_every: u64) -> Self {
        Self {
            log: Some(log),
            task: task.to_string(),
            scene_every,
            samples: 0,
            last_time: 0,
            error: None,
            bar: None,
            // never due: no quiet progress lines either
            last_line: f64::INFINITY,
        }
    }

    fn record(&mut self, result: Result<(), log::LogError>) {
        if let (Err(e), None) = (result, &self.error) {
            self.error = Some(e);
        }
    }

    /// Close the log (atomic rename) and report the first write error, if
    /// any. A log that could not be written whole (a full disk) is removed
    /// from tmp/ rather than left half-written.
    pub fn finish(mut self) -> Result<(), log::LogError> {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
        let temp = self.log.as_ref().map(|l| l.temp_path().to_path_buf());
        let result = match (self.error.take(), self.log.take()) {
            (Some(e), log) => {
                drop(log);
                Err(e)
            }
            (None, Some(log)) => log.finish(),
            (None, None) => Ok(()),
        };
        if result.is_err()
            && let Some(temp) = temp
        {
            let _ = std::fs::remove_file(temp);
        }
        result
    }

    pub fn metadata(&mut self, name: &str, map: &std::collections::BTreeMap<String, String>) {
        if let Some(log) = self.log.as_mut() {
            let r = log.metadata(name, map);
            self.record(r);
        }
    }
}

/// Field frames' clock: one second per unit of gamma/Delta0, so that a
/// viewer's timeline reads as the loading.
pub fn frame_time_ns(gamma_over_delta0: f64) -> u64 {
    (gamma_over_delta0.max(0.0) * 1e9).round() as u64
}

/// Largest colour of the field scenes, in units of the frame's mean shear
/// strain (the scale is relative, so every frame shows its own contrast).
pub const FIELD_COLOUR_MAX: f64 = 4.0;

/// A field frame's summary, as `/fields` carries it.
pub fn field_sample(frame: &FieldFrame) -> FieldSample {
    let (w, s) = (&frame.window.band, &frame.step.band);
    FieldSample {
        gamma_over_delta0: frame.gamma_over_delta0,
        window_end_gamma_over_delta0: frame.window.end_gamma_over_delta0,
        q_over_p0: frame.q_over_p0,
        mean_shear_strain: frame.window.mean(|l| l.shear),
        mean_d2min: frame.window.mean(|l| l.d2min),
        localization_index: w.index,
        band_contrast: w.contrast,
        band_mode: w.mode,
        band_normal: w.normal,
        band_psi_deg: w.psi_deg,
        step_localization_index: s.index,
        step_band_contrast: s.contrast,
        step_band_psi_deg: s.psi_deg,
    }
}

/// Write a field frame into `log`: its packing on
/// [`log::FIELD_SCENE_TOPIC`], each sphere coloured by the window's shear
/// strain over the frame's mean (0 blue .. [`FIELD_COLOUR_MAX`] red, the
/// scale in the channel's metadata), and its summary on [`log::FIELD_TOPIC`].
pub fn log_frame(log: &mut StageLog, frame: &FieldFrame) -> Result<(), log::LogError> {
    let time = frame_time_ns(frame.gamma_over_delta0);
    let sample = field_sample(frame);
    let mean = sample.mean_shear_strain;
    let spheres: Vec<SphereMarker> = frame
        .positions()
        .iter()
        .zip(&frame.particles.radius)
        .zip(&frame.window.strains)
        .map(|((x, &r), l)| SphereMarker {
            x: x.x,
            y: x.y,
            z: x.z,
            diameter: 2.0 * r,
            color: color_by(
                if mean > 0.0 { l.shear / mean } else { 0.0 },
                0.0,
                FIELD_COLOUR_MAX,
            ),
        })
        .collect();
    let mut scale: BTreeMap<String, String> = [
        ("colour_by", "incremental shear strain of the window, sqrt(tr(E_dev^2)/2), over its mean over the frame (/fields mean_shear_strain)"),
        ("colour_min", "0"),
        ("colour_map", "blue (0) through purple to red (max), opaque"),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect();
    scale.insert("colour_max".into(), FIELD_COLOUR_MAX.to_string());
    log.scene_on(log::FIELD_SCENE_TOPIC, time, "cell", &spheres, &scale)?;
    log.field_sample(time, &sample)
}

impl Monitor for LogMonitor {
    fn field_frame(&mut self, frame: &FieldFrame) {
        if let Some(log) = self.log.as_mut() {
            let r = log_frame(log, frame);
            self.record(r);
        }
    }

    fn sample(&mut self, s: &Sample, system: &System) {
        let o = &s.observables;
        let frictional = system.frictional();
        let sample = StageSample {
            stage: s.stage.to_string(),
            step: s.step,
            gamma: s.gamma,
            gamma_over_delta0: s.gamma_over_delta0,
            eps_v: s.eps_v,
            pressure: o.pressure,
            q_over_p0: Some(o.q / s.p0),
            qn_over_p0: Some(o.q_normal / s.p0),
            qt_over_p0: Some(o.q_tangential / s.p0),
            p_over_p0: Some(o.pressure / s.p0),
            phi: o.phi,
            z: o.z,
            kinetic_energy: o.kinetic_energy,
            unbalanced: o.unbalanced,
            relax_iterations: s.relax_iterations,
            sliding_fraction: frictional.then_some(o.sliding_fraction),
        };
        let time = s.step * NS_PER_STEP;
        self.last_time = time;
        let scene = self.scene_every > 0 && self.samples.is_multiple_of(self.scene_every);
        self.samples += 1;
        if let Some(log) = self.log.as_mut() {
            let r = log.series("/series", time, &sample);
            let r = r.and_then(|_| {
                if !scene {
                    return Ok(());
                }
                // spheres coloured by their number of contacts (0 blue .. 8 red)
                let z = system.contacts_per_particle();
                let cell = system.cell();
                let spheres: Vec<SphereMarker> = system
                    .particles()
                    .position
                    .iter()
                    .zip(&system.particles().radius)
                    .zip(&z)
                    .map(|((s, &r), &c)| {
                        let x = cell.to_real(&crate::physics::cell::wrap(*s));
                        SphereMarker {
                            x: x.x,
                            y: x.y,
                            z: x.z,
                            diameter: 2.0 * r,
                            color: color_by(c as f64, 0.0, 8.0),
                        }
                    })
                    .collect();
                log.scene(time, "cell", &spheres)
            });
            self.record(r);
        }
    }

    fn event(&mut self, level: Level, message: &str) {
        let level = match level {
            Level::Info => log::Level::Info,
            Level::Warning => log::Level::Warning,
            Level::Error => log::Level::Error,
        };
        if level != log::Level::Info {
            match &self.bar {
                Some(bar) => bar.println(format!("{}: {message}", self.task)),
                None => eprintln!("{}: {message}", self.task),
            }
        }
        let time = self.last_time;
        if let Some(log) = self.log.as_mut() {
            let r = log.event(time, level, &self.task, message);
            self.record(r);
        }
    }

    fn progress(&mut self, fraction: f64) {
        match &self.bar {
            Some(bar) => bar.set_position((fraction * 1000.0) as u64),
            None => {
                // a quiet line every 25%
                if fraction >= self.last_line + 0.25 || (fraction >= 1.0 && self.last_line < 1.0) {
                    self.last_line = fraction;
                    eprintln!("{}: {:.0}%", self.task, fraction * 100.0);
                }
            }
        }
    }
}
