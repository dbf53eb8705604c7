// Development harness: match precision and homography RMSE of every mmim pair (tuning aid).
use scc_loc::geometry::homography::{estimate_homography, HomographyParams};
use scc_loc::gpu::{GpuContext, GpuOptions};
use scc_loc::matching::features::LevelParams;
use scc_loc::matching::image::GrayImage;
use scc_loc::matching::mmim;
use scc_loc::matching::register::{match_images, Features, RegisterParams};

fn lv(s: &str) -> LevelParams {
    let v: Vec<usize> = s.split(',').map(|x| x.parse().unwrap()).collect();
    LevelParams { pool: v[0], stack_radius: v[1], stack_dilation: v[2] }
}

fn main() -> anyhow::Result<()> {
    let root = std::env::args().nth(1).unwrap_or("../shared/data/mmim".into());
    let filter = std::env::args().nth(2).unwrap_or_default();
    let ctx = GpuContext::new(&GpuOptions::default())?;
    let mut p = RegisterParams::default();
    if std::env::var("BASE").is_ok() { p.features = Features::Intensity; }
    if let Ok(v) = std::env::var("CONF") { p.dense.min_confidence = v.parse()?; }
    if let Ok(v) = std::env::var("COARSE") { p.structural.coarse = lv(&v); }
    if let Ok(v) = std::env::var("REFINE") { p.structural.refine_strides = v.split(',').map(|x| x.parse().unwrap()).collect(); }
    if let Ok(v) = std::env::var("TPX") { p.dense.template_px = v.parse()?; }
    if let Ok(v) = std::env::var("TAPS") { p.dense.template_taps = v.parse()?; }
    if let Ok(v) = std::env::var("SIG") { p.structural.sigmas = v.split(',').map(|x| x.parse().unwrap()).collect(); }
    if let Ok(v) = std::env::var("EPS") { p.structural.eps = v.parse()?; }
    if let Ok(v) = std::env::var("DENS") { p.dense.densify = v.parse()?; }
    if let Ok(v) = std::env::var("MARGIN") { p.dense.refine_margin = v.parse()?; }
    if let Ok(v) = std::env::var("SIDE") { p.max_side = v.parse()?; }
    if std::env::var("SOFT").is_ok() { p.dense.confidence = scc_loc::matching::Confidence::Softmax; }
    let mut ok = std::collections::BTreeMap::<String, (usize, usize)>::new();
    for pair in mmim::read_dataset(std::path::Path::new(&root))? {
        if !pair.name.contains(&filter) && !pair.category.contains(&filter) { continue; }
        let f = GrayImage::load(&pair.fixed)?;
        let m = GrayImage::load(&pair.moving)?;
        let t = std::time::Instant::now();
        let ms = match_images(&ctx, &f, &m, &p)?;
        let dt = t.elapsed().as_secs_f64();
        let h = mmim::from_gt_convention(&pair.gt.homography_moving_to_fixed);
        let errs: Vec<f64> = ms.iter().map(|x| { let q = mmim::apply(&h, [x.query[0] as f64, x.query[1] as f64]); ((q[0]-x.map[0] as f64).powi(2)+(q[1]-x.map[1] as f64).powi(2)).sqrt() }).collect();
        let ok3 = errs.iter().filter(|&&e| e <= 3.0).count();
        let (rmse, ninl) = match estimate_homography(&ms, &HomographyParams::default()) {
            Ok(fit) => (mmim::landmark_rmse(&pair.gt, &mmim::to_gt_convention(&fit.homography.to_rows())), fit.num_inliers),
            Err(_) => (f64::INFINITY, 0),
        };
        let e = ok.entry(pair.category.clone()).or_default();
        e.1 += 1; if rmse <= 5.0 { e.0 += 1; }
        println!("{:16} {:12} n={:5} p3={:.2} inl={:4} rmse={:8.2} {:.2}s", pair.category, pair.name, ms.len(), ok3 as f64 / ms.len().max(1) as f64, ninl, rmse, dt);
    }
    for (k, v) in ok { println!("{k}: {}/{}", v.0, v.1); }
    Ok(())
}
