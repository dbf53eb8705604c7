// Development harness: match precision and homography RMSE of every mmim pair (tuning aid).

use scc_loc::gpu::{GpuContext, GpuOptions};
use scc_loc::imaging::GrayImage;
use scc_loc::matching::mmim;
use scc_loc::matching::structural::features::LevelParams;
use scc_loc::matching::structural::register::{register, Features, RegisterParams};

fn lv(s: &str) -> LevelParams {
    let v: Vec<usize> = s.split(',').map(|x| x.parse().unwrap()).collect();
    LevelParams { pool: v[0], stack_radius: v[1], stack_dilation: v[2] }
}

fn main() -> anyhow::Result<()> {
    let root = std::env::args().nth(1).unwrap_or("data/mmim".into());
    let filter = std::env::args().nth(2).unwrap_or_default();
    let ctx = GpuContext::new(&GpuOptions::default())?;
    let mut p = RegisterParams::default();
    if std::env::var("BASE").is_ok() {
        p.features = Features::Intensity;
    }
    if let Ok(v) = std::env::var("CONF") {
        p.dense.min_confidence = v.parse()?;
    }
    if let Ok(v) = std::env::var("COARSE") {
        p.structural.coarse = lv(&v);
    }
    if let Ok(v) = std::env::var("REFINE") {
        p.structural.refine_strides = v.split(',').map(|x| x.parse().unwrap()).collect();
    }
    if let Ok(v) = std::env::var("TPX") {
        p.dense.template_px = v.parse()?;
    }
    if let Ok(v) = std::env::var("TAPS") {
        p.dense.template_taps = v.parse()?;
    }
    if let Ok(v) = std::env::var("SIG") {
        p.structural.sigmas = v.split(',').map(|x| x.parse().unwrap()).collect();
    }
    if let Ok(v) = std::env::var("EPS") {
        p.structural.eps = v.parse()?;
    }
    if let Ok(v) = std::env::var("DENS") {
        p.dense.densify = v.parse()?;
    }
    if let Ok(v) = std::env::var("MARGIN") {
        p.dense.refine_margin = v.parse()?;
    }
    if let Ok(v) = std::env::var("SIDE") {
        p.max_side = v.parse()?;
    }
    if std::env::var("SOFT").is_ok() {
        p.dense.confidence = scc_loc::matching::structural::Confidence::Softmax;
    }
    let mut ok = std::collections::BTreeMap::<String, (usize, usize)>::new();
    for pair in mmim::read_dataset(std::path::Path::new(&root))? {
        if !pair.name.contains(&filter) && !pair.category.contains(&filter) {
            continue;
        }
        let f = GrayImage::load(&pair.fixed)?;
        let m = GrayImage::load(&pair.moving)?;
        let t = std::time::Instant::now();
        let r = register(&ctx, &f, &m, &p);
        let dt = t.elapsed().as_secs_f64();
        let (rmse, ninl, n, gi, hy) = match &r {
            Ok(r) => (mmim::landmark_rmse(&pair.gt, &mmim::to_gt_convention(&r.homography)), r.num_inliers, r.matches.len(), r.global_inliers, r.hypothesis),
            Err(e) => {
                eprintln!("{e}");
                (f64::INFINITY, 0, 0, 0, (0.0, 0.0))
            }
        };
        let ok3 = 0usize;
        let ms = vec![0; n];
        let e = ok.entry(pair.category.clone()).or_default();
        e.1 += 1;
        if rmse <= 5.0 {
            e.0 += 1;
        }
        let _ = ok3;
        println!("{:16} {:12} n={:5} inl={:4} g={:4} hyp={:?} rmse={:8.2} {:.2}s", pair.category, pair.name, ms.len(), ninl, gi, hy, rmse, dt);
    }
    for (k, v) in ok {
        println!("{k}: {}/{}", v.0, v.1);
    }
    Ok(())
}
