//! The assemble and evaluate stages on synthetic probes with known answers:
//! probes whose stress changes come from a chosen transversely isotropic
//! tensor (linear in the strain, so every sweep is one flat plateau), along
//! a family of states whose discriminant changes sign at a known point.

use nalgebra::Matrix3;
use shearband::analysis::acoustic::{
    Coefficients, LocalizationParams, Moduli, StiffnessTensor, Verdict,
};
use shearband::analysis::plateau::PlateauParams;
use shearband::physics::linear_response::{Branch, COMPONENTS, LinearResponse};
use shearband::physics::relax::RelaxReport;
use shearband::stages::assemble::{
    LabelledProbe, PlateauChoice, StateTensor, assemble, component_name,
};
use shearband::stages::evaluate::{
    EvaluateInput, PreparedSummary, StateInput, TensorSource, evaluate,
};
use shearband::stages::linear::LinearTensor;
use shearband::stages::probe::ForwardSigns;
use shearband::stages::probe::{ContactChanges, Direction, ProbeResult, Sign, amplitudes};

const GS: f64 = 29e9;

fn relaxed(converged: bool) -> RelaxReport {
    RelaxReport {
        iterations: 100,
        unbalanced: 1e-9,
        kinetic_ratio: 0.0,
        pressure: 2e5,
        stress_error: 0.0,
        converged,
    }
}

/// The probes of a state whose response is `a` : dEps exactly.
fn probes_of(a: &StiffnessTensor, state: &str) -> Vec<LabelledProbe> {
    let mut out = Vec::new();
    for d in Direction::ALL {
        for amp in amplitudes(1e-7, 1e-4, 2) {
            let e = -amp; // any sign: the response is linear
            let deps = d.strain(e);
            let dsigma = Matrix3::from_fn(|i, j| {
                let mut s = 0.0;
                for p in 0..3 {
                    for q in 0..3 {
                        s += a.get(i, j, p, q) * deps[(p, q)];
                    }
                }
                s
            });
            out.push(LabelledProbe {
                label: format!("probe@{state}/{}+/{amp:.2e}", d.label()),
                result: ProbeResult {
                    direction: d,
                    sign: Sign::Forward,
                    amplitude: amp,
                    increment: e,
                    dsigma,
                    dsigma_normal: dsigma,
                    dsigma_tangential: Matrix3::zeros(),
                    unbalanced_start: 1e-3,
                    reference: relaxed(true),
                    probed: relaxed(true),
                    contacts_before: 100,
                    contacts_after: 100,
                    sliding_before: 0,
                    sliding_after: 0,
                    changes: ContactChanges::default(),
                },
            });
        }
    }
    out
}

/// Moduli on a path through onset: A3311 grows with t and reaches the value
/// that makes the quadratic in c^2 a perfect square (D = 0, double root at
/// psi_star) at t = 1.
fn moduli_at(t: f64, psi_star: f64) -> Moduli {
    let a3333 = 3.0e8;
    let a1111 = a3333 * psi_star.to_radians().tan().powi(4);
    let (a1212, a1133) = (1.0e8, 1.5e8);
    let b = ((a1111 * a3333).sqrt() + a1212).powi(2);
    let a3311_star = b / (a1212 + a1133) - a1212;
    Moduli {
        a1111,
        a3333,
        a1133,
        a3311: a3311_star * (0.7 + 0.3 * t),
        a1212,
    }
}

fn tensor_state(a: &StiffnessTensor, state: &str) -> StateTensor {
    let params = PlateauParams::default();
    assemble(&probes_of(a, state), &params, PlateauChoice::Elastic, false).unwrap()
}

#[test]
fn assemble_recovers_every_measured_component() {
    let m = moduli_at(0.5, 50.0);
    let a = StiffnessTensor::transversely_isotropic_from_moduli(&m, 0.6e8);
    let t = tensor_state(&a, "0.5");
    assert_eq!(t.sweeps.len(), 3 * 3 + 2);
    for s in &t.sweeps {
        let p = s
            .plateaus
            .elastic
            .as_ref()
            .expect("flat sweep is a plateau");
        assert_eq!(p.indices.len(), 7, "{}", s.component);
        let d = s.component.as_bytes();
        let idx = |k: usize| (d[k] - b'1') as usize;
        let exact = a.get(idx(1), idx(2), idx(3), idx(4));
        assert!(
            (p.value - exact).abs() <= 1e-9 * exact.abs(),
            "{}: {} vs {exact}",
            s.component,
            p.value
        );
        assert!(s.plateaus.inelastic.is_none());
    }
    // exact transverse isotropy: every axisymmetry check is ~0
    assert_eq!(t.axisymmetry.len(), 4);
    for c in &t.axisymmetry {
        assert!(c.elastic.unwrap() < 1e-9, "{c:?}");
    }
    assert_eq!(component_name(0, 0, 2, 2), "A1133");
}

#[test]
fn evaluate_finds_the_onset_and_its_angle_and_the_scan_agrees() {
    let psi_star = 50.0;
    // states: isotropic, then t = 0, 0.5, 1.5, 2 (the double root at t = 1
    // lies between the third and fourth)
    let iso = StiffnessTensor::isotropic(2e8, 1.2e8);
    let ts = [0.0, 0.5, 1.5, 2.0];
    let mut tensors = vec![tensor_state(&iso, "0.0")];
    for &t in &ts {
        let m = moduli_at(t, psi_star);
        let a = StiffnessTensor::transversely_isotropic_from_moduli(&m, 0.6e8);
        tensors.push(tensor_state(&a, &t.to_string()));
    }
    let input = input_of(&[0.0, 0.1, 0.2, 0.3, 0.4], &tensors);
    let report = evaluate(&input, &LocalizationParams::default()).unwrap();

    // the isotropic state: D exactly 0, no band, no NaN
    let s0 = &report.states[0];
    assert_eq!(s0.verdict, Some(Verdict::Isotropic));
    assert_eq!(s0.discriminant_over_gs4, Some(0.0));
    assert_eq!(s0.cos2_psi, None);

    // the sign of D against the closed form on the designed moduli
    for (k, &t) in ts.iter().enumerate() {
        let c = Coefficients::from_moduli(&moduli_at(t, psi_star));
        let s = &report.states[k + 1];
        let d = s.discriminant_over_gs4.unwrap();
        assert!(
            (d - c.discriminant() / GS.powi(4)).abs() <= 1e-9 * d.abs(),
            "state {k}: {d:e}"
        );
        assert_eq!(d < 0.0, t < 1.0, "state t = {t}: D/Gs^4 = {d:e}");
        assert!(s.scan.unwrap().agrees, "state t = {t}: {:?}", s.scan);
    }
    // onset interpolated between t = 0.5 (gamma 0.2) and t = 1.5 (gamma 0.3)
    let onset = report.onset_gamma_over_delta0.expect("an onset");
    assert!((0.2..=0.3).contains(&onset), "onset {onset}");
    let scan_onset = report.onset_scan_gamma_over_delta0.expect("a scan onset");
    assert!((0.2..=0.3).contains(&scan_onset), "scan onset {scan_onset}");
    // the angle near the designed double root (interpolated between states
    // on either side of it)
    let psi = report.psi_deg.unwrap();
    assert!((psi - psi_star).abs() < 3.0, "psi {psi} vs {psi_star}");
    assert_eq!(report.onset_before_peak, Some(true));
    assert!(report.unconverged_probes.is_empty());
    // the bracket: the states on either side of the double root
    assert_eq!(report.onset_bracket, Some([0.2, 0.3]));
    // along this path the roots and the paper's sign change of D agree
    let paper = report
        .onset_paper_gamma_over_delta0
        .expect("a sign change of D");
    assert!((0.2..=0.3).contains(&paper), "paper onset {paper}");
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    // read at each probe amplitude of the window (the sweeps are flat) the
    // onset is the same
    let window: Vec<f64> = report
        .onset_vs_reference_amplitude
        .iter()
        .map(|o| o.amplitude)
        .collect();
    assert_eq!(window.len(), 2, "{window:?}");
    for o in &report.onset_vs_reference_amplitude {
        assert!((2e-5..=2e-4).contains(&o.amplitude));
        assert_eq!(o.onset_bracket, Some([0.2, 0.3]));
        assert!((o.onset_gamma_over_delta0.unwrap() - onset).abs() < 1e-9);
    }
    let text = report.summary();
    assert!(text.contains("onset of localization"), "{text}");
    assert!(text.contains("in [0.200, 0.300]"), "{text}");
}

fn input_of<'a>(gammas: &[f64], tensors: &'a [StateTensor]) -> EvaluateInput<'a> {
    EvaluateInput {
        pipeline: "synthetic".into(),
        prepared: PreparedSummary {
            phi: 0.64,
            z: 6.0,
            z_no_rattlers: 6.1,
            p: 2e5,
            delta0: 1e-3,
        },
        states: gammas
            .iter()
            .zip(tensors)
            .map(|(&g, tensor)| StateInput {
                target_gamma_over_delta0: g,
                gamma_over_delta0: g,
                q_over_p0: g,
                qn_over_p0: g,
                qt_over_p0: 0.0,
                snapshot: "0".repeat(64),
                tensor,
                linear: None,
            })
            .collect(),
        peak_q_over_p0: Some(1.0),
        peak_gamma_over_delta0: Some(0.8),
        peak_reached: true,
        qt_peak_gamma_over_delta0: Some(0.25),
        tensor: TensorSource::Probes,
    }
}

/// T1 changes sign between two states (so D turns positive, the paper's
/// onset) while P stays positive on [0, 1]: no band, no onset.
#[test]
fn a_sign_change_of_t1_without_a_root_is_no_onset() {
    let first = Moduli {
        a1111: 3.0e8,
        a3333: 3.0e8,
        a1133: 1.0e8,
        a3311: 1.0e8,
        a1212: 1.2e8,
    };
    let second = Moduli {
        a1111: 5.0e8,
        a3333: 3.0e8,
        a1133: 0.5e8,
        a3311: 0.5e8,
        a1212: 1.0e8,
    };
    let (c1, c2) = (
        Coefficients::from_moduli(&first),
        Coefficients::from_moduli(&second),
    );
    assert!(c1.t1 > 0.0 && c2.t1 < 0.0);
    assert!(c1.discriminant() < 0.0 && c2.discriminant() > 0.0);
    let tensors: Vec<StateTensor> = [first, second]
        .iter()
        .enumerate()
        .map(|(k, m)| {
            let a = StiffnessTensor::transversely_isotropic_from_moduli(m, 0.6e8);
            tensor_state(&a, &k.to_string())
        })
        .collect();
    let report = evaluate(
        &input_of(&[0.1, 0.2], &tensors),
        &LocalizationParams::default(),
    )
    .unwrap();
    assert!(report.onset_paper_gamma_over_delta0.is_some());
    assert_eq!(report.onset_gamma_over_delta0, None);
    assert_eq!(report.onset_bracket, None);
    assert_eq!(report.onset_scan_gamma_over_delta0, None);
    for s in &report.states {
        assert_eq!(s.verdict, Some(Verdict::Stable));
        assert!(s.scan.unwrap().agrees && s.scan.unwrap().closed_form_agrees);
    }
    assert_eq!(report.states[1].paper_band, Some(true));
    assert!(report.errors.is_empty(), "{:?}", report.errors);
}

/// A measured tensor whose 1-3 shear differs from its 1-2 shear enough to
/// move the verdict: the closed form (A1212) and the scan (A1313) disagree,
/// and the report lists it as an error, not a note.
#[test]
fn a_scan_that_disagrees_with_the_closed_form_is_an_error() {
    let m = moduli_at(1.5, 50.0); // a band from the closed form's moduli
    let a = StiffnessTensor::transversely_isotropic_from_moduli(&m, 0.6e8);
    let mut stiff = a.clone();
    // A1313 a tenth of A1212: the 1-3 plane is much softer in shear
    for (x, y, u, w) in [(0, 2, 0, 2), (2, 0, 2, 0), (0, 2, 2, 0), (2, 0, 0, 2)] {
        stiff.set(x, y, u, w, 0.1 * a.get(0, 1, 0, 1));
    }
    let tensors = vec![tensor_state(&stiff, "x")];
    let report = evaluate(&input_of(&[0.3], &tensors), &LocalizationParams::default()).unwrap();
    let s = &report.states[0];
    assert_eq!(s.verdict, Some(Verdict::Band));
    let scan = s.scan.unwrap();
    assert!(scan.min_det_q_over_gs3 > 0.0 && !scan.agrees, "{scan:?}");
    assert!(scan.closed_form_agrees);
    assert_eq!(s.errors.len(), 1, "{:?}", s.errors);
    assert!(report.errors[0].contains("A1313"), "{:?}", report.errors);
    assert!(report.summary().contains("ERROR"));
}

#[test]
fn unconverged_probes_are_left_out_and_named() {
    let a = StiffnessTensor::isotropic(2e8, 1.2e8);
    let mut probes = probes_of(&a, "0.0");
    probes[3].result.probed.converged = false;
    probes[3].result.dsigma *= 5.0; // a wrong value that must not be used
    let name = probes[3].label.clone();
    let t = assemble(
        &probes,
        &PlateauParams::default(),
        PlateauChoice::Elastic,
        false,
    )
    .unwrap();
    assert_eq!(t.unconverged, [name]);
    let s = t.forward("A1111").unwrap();
    assert_eq!(s.excluded.len(), 1);
    assert_eq!(s.points.len(), 6);
    let v = s.plateau_value(PlateauChoice::Elastic).unwrap();
    assert!((v - a.get(0, 0, 0, 0)).abs() < 1e-9 * v);
    assert!(s.plateaus.notes.iter().any(|n| n.contains("unconverged")));
}

#[test]
fn at_reference_reads_the_sweep_at_5e5_whatever_its_spacing() {
    // A1111 linear in log10(amplitude): read at 5e-5 it is exact, for 2, 3 or
    // 4 probes per decade
    let value = |a: f64| 4e8 + 2e7 * a.log10();
    for per_decade in [2, 3, 4] {
        let template = probes_of(&StiffnessTensor::isotropic(2e8, 1.2e8), "x")[0].clone();
        assert_eq!(template.result.direction, Direction::E11);
        let mut probes = Vec::new();
        for amp in amplitudes(1e-7, 1e-3, per_decade) {
            let mut p = template.clone();
            p.label = format!("{amp:e}");
            p.result.amplitude = amp;
            p.result.increment = -amp;
            p.result.dsigma = Matrix3::zeros();
            p.result.dsigma[(0, 0)] = value(amp) * -amp;
            probes.push(p);
        }
        let t = assemble(
            &probes,
            &PlateauParams::default(),
            PlateauChoice::AtReference,
            false,
        )
        .unwrap();
        let s = t.forward("A1111").unwrap();
        let r = s.at_reference.as_ref().unwrap();
        assert!(
            (r.value / value(5e-5) - 1.0).abs() < 1e-12,
            "{per_decade} per decade: {} vs {}",
            r.value,
            value(5e-5)
        );
        assert_eq!(t.used("A1111"), Some(r.value));
        assert!(!s.plateau_points(PlateauChoice::AtReference).is_empty());
    }
}

#[test]
fn plateaus_carry_their_contact_changes_and_sliding_is_not_elastic() {
    let a = StiffnessTensor::isotropic(2e8, 1.2e8);
    let mut probes = probes_of(&a, "0.0");
    // E12 probes: a contact opens and one stops sliding in each
    for p in probes
        .iter_mut()
        .filter(|p| p.result.direction == Direction::E12)
    {
        p.result.changes.opened = 1;
        p.result.changes.stopped_sliding = 1;
    }
    // E11 probes: contacts start sliding at the third amplitude
    let e11: Vec<usize> = (0..probes.len())
        .filter(|&k| probes[k].result.direction == Direction::E11)
        .collect();
    probes[e11[2]].result.changes.started_sliding = 3;
    let t = assemble(
        &probes,
        &PlateauParams::default(),
        PlateauChoice::Elastic,
        false,
    )
    .unwrap();
    let s = t.forward("A1212").unwrap();
    assert!(s.plateaus.elastic.is_some());
    let c = s.plateau_changes.elastic.expect("elastic changes");
    assert_eq!(
        c,
        ContactChanges {
            opened: 7,
            closed: 0,
            started_sliding: 0,
            stopped_sliding: 7
        }
    );
    assert_eq!(s.plateau_changes.elastic_max_started_sliding, Some(0));
    assert_eq!(s.plateau_changes.inelastic, None);
    // every component of the E11 probes loses its elastic plateau
    for name in ["A1111", "A2211", "A3311"] {
        let s = t.forward(name).unwrap();
        assert!(
            s.plateaus.elastic.is_none(),
            "{name}: {:?}",
            s.plateaus.elastic
        );
        assert_eq!(s.plateau_changes.elastic, None);
        assert_eq!(s.plateaus.withheld.len(), 1, "{name}");
        assert_eq!(s.plateaus.withheld[0].level, "elastic");
        assert!(s.plateaus.withheld[0].reason.contains("sliding"));
        assert_eq!(t.used(name), None);
    }
    // the others keep theirs
    assert!(t.used("A2222").is_some());
}

/// A linear-response tensor holding `a` on `branch` (nothing of a solve).
fn linear_of(a: &StiffnessTensor, branch: Branch) -> LinearResponse {
    let mut voigt = [[0.0; 6]; 6];
    for (r, &(i, j)) in COMPONENTS.iter().enumerate() {
        for (c, &(p, q)) in COMPONENTS.iter().enumerate() {
            voigt[r][c] = a.get(i, j, p, q);
        }
    }
    LinearResponse {
        branch,
        voigt,
        columns: Vec::new(),
        load_bearing: 100,
        rattlers: 0,
        contacts: 300,
        rattler_contacts: 0,
        at_limit: 0,
        may_slide: 0,
        unknowns: 600,
        solver: "synthetic".into(),
        residual: 0.0,
    }
}

/// The designed path fed as linear-response tensors (`analysis.tensor =
/// "sliding"`), while the probes hold an isotropic tensor at every state:
/// the onset is the designed one, the report gives both branches beside
/// the probes, `used` is the sliding branch's, and the onset of each
/// source is listed (the probes' isotropic path has none).
#[test]
fn a_linear_response_feeds_the_acoustic_tensor_when_asked() {
    let psi_star = 50.0;
    let iso = StiffnessTensor::isotropic(2e8, 1.2e8);
    let ts = [0.0, 0.5, 1.5, 2.0];
    let probes: Vec<StateTensor> = (0..5).map(|k| tensor_state(&iso, &k.to_string())).collect();
    let mut linear = vec![LinearTensor {
        forward: ForwardSigns::ISOTROPIC,
        responses: vec![
            linear_of(&iso, Branch::Elastic),
            linear_of(&iso, Branch::Sliding),
        ],
    }];
    for &t in &ts {
        let a = StiffnessTensor::transversely_isotropic_from_moduli(&moduli_at(t, psi_star), 0.6e8);
        linear.push(LinearTensor {
            forward: ForwardSigns::ISOTROPIC,
            responses: vec![
                linear_of(&iso, Branch::Elastic),
                linear_of(&a, Branch::Sliding),
            ],
        });
    }
    let mut input = input_of(&[0.0, 0.1, 0.2, 0.3, 0.4], &probes);
    for (s, l) in input.states.iter_mut().zip(&linear) {
        s.linear = Some(l);
    }
    input.tensor = TensorSource::Sliding;
    let report = evaluate(&input, &LocalizationParams::default()).unwrap();
    assert_eq!(report.tensor, TensorSource::Sliding);
    let onset = report.onset_gamma_over_delta0.expect("an onset");
    assert!((0.2..=0.3).contains(&onset), "onset {onset}");
    assert_eq!(report.onset_bracket, Some([0.2, 0.3]));
    assert!((report.psi_deg.unwrap() - psi_star).abs() < 3.0);
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    let last = &report.states[4].moduli["A3311"];
    let designed = moduli_at(2.0, psi_star).a3311;
    assert!((last.linear_sliding.unwrap() / designed - 1.0).abs() < 1e-12);
    assert_eq!(last.used, last.linear_sliding);
    assert!((last.linear_elastic.unwrap() / iso.get(2, 2, 0, 0) - 1.0).abs() < 1e-12);
    assert!((last.elastic.unwrap() / iso.get(2, 2, 0, 0) - 1.0).abs() < 1e-9);
    let by: Vec<(TensorSource, Option<f64>)> = report
        .onset_by_tensor
        .iter()
        .map(|o| (o.tensor, o.onset_gamma_over_delta0))
        .collect();
    assert_eq!(by.len(), 3, "{by:?}");
    assert_eq!(by[0], (TensorSource::Probes, None));
    assert_eq!(by[1], (TensorSource::Elastic, None));
    assert_eq!(by[2], (TensorSource::Sliding, Some(onset)));
}
