//! The telemetry as measurements in the pose refinement: a MAP estimate whose prior weights are
//! σ_px / σ_prior, on synthetic scenes with known truth (a camera, 3D points on a DSM with
//! buildings, pixel noise, outliers).

mod common;

use scc_loc::geometry::synthetic::{scene, SceneParams};
use scc_loc::pose::refine::{levenberg_marquardt, Priors};
use scc_loc::pose::{
    estimate_pose, estimate_pose_map, lift_matches, Correspondence, PoseError, PoseEstimate, PoseParams, PriorSigmas, TelemetryPrior, LAMBDA_PITCH,
    LAMBDA_ROLL, REFINE_MAX_ITERATIONS,
};

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Correspondences of a scene tilted enough (−72°) for its perspective to show the pitch.
fn tilted(n_matches: usize, noise_px: f64, seed: u64) -> (scc_loc::geometry::synthetic::Scene, Vec<Correspondence>) {
    let s = scene(&SceneParams { n_matches, outlier_ratio: 0.2, noise_px, pitch_deg: -72.0, yaw_deg: 40.0, seed, ..Default::default() });
    let l = lift_matches(&s.matches, 1.0, |px| px, &s.dsm);
    (s, l.correspondences)
}

fn with_pitch_sigma(pitch_deg: f64, sigma_pitch_deg: f64) -> TelemetryPrior {
    TelemetryPrior { pitch_deg: Some(pitch_deg), sigmas: PriorSigmas { pitch_deg: sigma_pitch_deg, ..PriorSigmas::default() }, ..TelemetryPrior::default() }
}

fn pose(corr: &[Correspondence], s: &scc_loc::geometry::synthetic::Scene, prior: &TelemetryPrior) -> PoseEstimate {
    estimate_pose_map(corr, &s.k, prior, &PoseParams::default()).expect("pose")
}

#[test]
fn a_loose_pitch_prior_lets_good_matches_correct_a_wrong_telemetry_pitch() {
    let (s, corr) = tilted(800, 0.5, 21);
    let truth = -72.0;
    // Telemetry 3° off, trusted to ±20°: the matches decide.
    let est = pose(&corr, &s, &with_pitch_sigma(truth + 3.0, 20.0));
    eprintln!("loose prior: pitch {:.3}° (σ {:?}), centre error {:.3} m", est.attitude.pitch, est.pitch_sigma_deg, dist(est.centre, s.centre));
    assert!((est.attitude.pitch - truth).abs() < 0.3, "pitch {} vs truth {truth}", est.attitude.pitch);
    assert!(dist(est.centre, s.centre) < 1.0, "centre error {} m", dist(est.centre, s.centre));
    // The posterior σ is the matches' own here, well under the prior's.
    let sp = est.pitch_sigma_deg.expect("pitch σ");
    assert!(sp < 0.5, "posterior pitch σ {sp}°");
}

#[test]
fn a_tight_pitch_prior_keeps_the_telemetry_pitch() {
    let (s, corr) = tilted(800, 0.5, 21);
    let told = -72.0 + 3.0;
    let est = pose(&corr, &s, &with_pitch_sigma(told, 1e-3));
    eprintln!("tight prior: pitch {:.4}°, σ {:?}", est.attitude.pitch, est.pitch_sigma_deg);
    // The data still pull by σ_prior²/(σ_prior² + σ_data²) of the 3° (σ_data ≈ 0.02° here):
    // about 0.01°, against the 3° a loose prior moves.
    assert!((est.attitude.pitch - told).abs() < 0.02, "pitch {} vs telemetry {told}", est.attitude.pitch);
    // The posterior σ cannot exceed the prior's by more than the residual scale allows: it is
    // the prior's to within the σ̂/σ_px ratio (the residuals grow with the 3° misfit).
    let sp = est.pitch_sigma_deg.expect("pitch σ");
    assert!(sp < 0.01, "posterior pitch σ {sp}°");
}

#[test]
fn the_posterior_sigma_shrinks_with_more_matches_and_a_tighter_prior() {
    let truth = -72.0;
    let sigma = |n: usize, sp: f64| {
        let (s, corr) = tilted(n, 1.0, 5);
        let e = pose(&corr, &s, &with_pitch_sigma(truth, sp));
        (e.pitch_sigma_deg.expect("pitch σ"), e.yaw_sigma_deg.expect("yaw σ"), e.uncertainty_m)
    };
    let (few, few_yaw, few_u) = sigma(100, 5.0);
    let (many, many_yaw, many_u) = sigma(1600, 5.0);
    eprintln!("σ_pitch {few:.4}° → {many:.4}°, σ_yaw {few_yaw:.4}° → {many_yaw:.4}°, U {few_u:.3} → {many_u:.3} m");
    // 16× the matches: about a quarter of the σ (√16), at least halved.
    assert!(many < 0.5 * few && many_yaw < 0.5 * few_yaw && many_u < 0.5 * few_u);
    let (loose, _, loose_u) = sigma(100, 5.0);
    let (tight, _, tight_u) = sigma(100, 0.02);
    eprintln!("prior σ 5° → 0.02°: σ_pitch {loose:.4}° → {tight:.4}°, U {loose_u:.3} → {tight_u:.3} m");
    assert!(tight < 0.5 * loose && tight < 0.025, "σ_pitch {tight}° with a 0.02° prior (loose: {loose}°)");
    // A pitch pinned down takes the tilt–translation trade-off away from the position too.
    assert!(tight_u < loose_u);
}

#[test]
fn the_default_sigmas_reproduce_the_papers_lambdas() {
    // The old refinement: λ_roll = 1000, λ_pitch = 15/° multiplying the residuals. At 1 px of
    // pixel noise the default σs give the same weights, so the same optimum.
    let mut rng = common::rng("the_default_sigmas_reproduce_the_papers_lambdas");
    for _ in 0..3 {
        let p = SceneParams {
            n_matches: 400,
            outlier_ratio: 0.3,
            noise_px: 1.0,
            pitch_deg: rng.uniform(-88.0, -70.0),
            yaw_deg: rng.uniform(-180.0, 180.0),
            seed: rng.next_u64(),
            ..Default::default()
        };
        let s = scene(&p);
        let corr = lift_matches(&s.matches, 1.0, |px| px, &s.dsm).correspondences;
        // The telemetry pitch 1° off, so the prior pulls against the matches.
        let told = p.pitch_deg + 1.0;
        let new = estimate_pose(&corr, &s.k, Some(told), &PoseParams::default()).expect("pose");
        assert!((0.85..1.15).contains(&new.pixel_noise_px), "σ_px {} for 1 px noise", new.pixel_noise_px);
        // The old objective on the same inliers, from the new optimum.
        let o = nalgebra::Vector3::from(new.origin);
        let inl: Vec<Correspondence> = corr
            .iter()
            .zip(&new.inliers)
            .filter(|(_, &b)| b)
            .map(|(c, _)| Correspondence { query: c.query, world: [c.world[0] - o.x, c.world[1] - o.y, c.world[2] - o.z] })
            .collect();
        let old = levenberg_marquardt(&inl, &s.k, &new.pose, &Priors::roll_pitch(LAMBDA_ROLL, LAMBDA_PITCH, Some(told)), REFINE_MAX_ITERATIONS);
        assert!(old.converged);
        // The matches alone, for the size of the priors' pull.
        let free = levenberg_marquardt(&inl, &s.k, &new.pose, &Priors::none(), REFINE_MAX_ITERATIONS);
        let (oc, fc) = (old.pose.centre() + o, free.pose.centre() + o);
        let d = dist(new.centre, [oc.x, oc.y, oc.z]);
        let pull = dist([fc.x, fc.y, fc.z], [oc.x, oc.y, oc.z]);
        let dp = (new.attitude.pitch - old.pose.attitude().pitch).abs();
        let pull_p = (free.pose.attitude().pitch - old.pose.attitude().pitch).abs();
        let w = (new.pixel_noise_px - 1.0).abs();
        eprintln!("σ_px {:.3}: centre {d:.4} m (pull {pull:.3} m), pitch {dp:.5}° (pull {pull_p:.4}°) from the old λ optimum", new.pixel_noise_px);
        // The weights differ from the old ones by the factor σ̂_px (a few % off 1), which moves
        // the optimum by about that share of the priors' whole pull, never more than twice it.
        assert!(d <= 2.0 * w * pull + 1e-3 && dp <= 2.0 * w * pull_p + 1e-4, "centre {d} m, pitch {dp}° from the old optimum");
    }
}

#[test]
fn heading_and_height_priors_join_only_when_their_sigma_is_set() {
    let (s, corr) = tilted(300, 1.0, 8);
    let base = TelemetryPrior::pitch(Some(-72.0));
    let plain = pose(&corr, &s, &base);
    // A heading and a height given but no σ: no term in the refinement, the same estimate (to
    // rounding: the heading still places the PnP RANSAC's attitude starts, which end in the same
    // inliers and optimum).
    let unused = pose(&corr, &s, &TelemetryPrior { yaw_deg: Some(60.0), height_above_ground_m: Some(10.0), ..base });
    assert_eq!(plain.inliers, unused.inliers);
    assert!(dist(plain.centre, unused.centre) < 1e-6, "{:?} vs {:?}", plain.centre, unused.centre);
    // A heading 20° off trusted to 0.001°: the heading follows the telemetry.
    let sig = PriorSigmas { yaw_deg: Some(1e-3), ..PriorSigmas::default() };
    let held = pose(&corr, &s, &TelemetryPrior { yaw_deg: Some(60.0), sigmas: sig, ..base });
    let dyaw = (held.attitude.yaw - 60.0 + 540.0).rem_euclid(360.0) - 180.0;
    assert!(dyaw.abs() < 0.1, "yaw {} vs the telemetry's 60", held.attitude.yaw);
    // A heading prior that agrees with the matches (the truth, 40°) narrows the posterior; a
    // wrong one inflates the residual variance σ̂² instead, as it should.
    let agreed = pose(&corr, &s, &TelemetryPrior { yaw_deg: Some(40.0), sigmas: sig, ..base });
    assert!(agreed.yaw_sigma_deg.unwrap() < 0.5 * plain.yaw_sigma_deg.unwrap(), "{:?} vs {:?}", agreed.yaw_sigma_deg, plain.yaw_sigma_deg);
    // A height above the ground 10 % too high, trusted to 0.01 %: the camera rises with it.
    let above = plain.centre[2] - plain.inlier_ground_elevation_m;
    let sig = PriorSigmas { height_frac: Some(1e-4), ..PriorSigmas::default() };
    let lifted = pose(&corr, &s, &TelemetryPrior { height_above_ground_m: Some(above * 1.1), sigmas: sig, ..base });
    let got = lifted.centre[2] - lifted.inlier_ground_elevation_m;
    assert!((got - above * 1.1).abs() < 0.01 * above, "height {got} m vs the telemetry's {}", above * 1.1);
}

#[test]
fn invalid_sigmas_are_named_errors() {
    let (s, corr) = tilted(100, 1.0, 3);
    for (sig, field) in [
        (PriorSigmas { pitch_deg: 0.0, ..PriorSigmas::default() }, "sigma_pitch_deg"),
        (PriorSigmas { roll_deg: f64::NAN, ..PriorSigmas::default() }, "sigma_roll_deg"),
        (PriorSigmas { yaw_deg: Some(-1.0), ..PriorSigmas::default() }, "sigma_yaw_deg"),
        (PriorSigmas { height_frac: Some(f64::INFINITY), ..PriorSigmas::default() }, "sigma_height_frac"),
    ] {
        let e = estimate_pose_map(&corr, &s.k, &TelemetryPrior { sigmas: sig, ..TelemetryPrior::pitch(Some(-72.0)) }, &PoseParams::default()).unwrap_err();
        assert!(matches!(e, PoseError::InvalidSigma { field: f, .. } if f == field), "{e}");
        assert!(e.to_string().contains(field), "{e}");
    }
}
