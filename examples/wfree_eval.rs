// Development harness: match precision of every mmim pair against the ground-truth homography.
use scc_loc::gpu::{GpuContext, GpuOptions};
use scc_loc::matching::image::GrayImage;
use scc_loc::matching::mmim;
use scc_loc::matching::register::{match_images, Features, RegisterParams};

fn main() -> anyhow::Result<()> {
    let root = std::env::args().nth(1).unwrap_or("../shared/data/mmim".into());
    let base = std::env::args().nth(2).map(|s| s == "intensity").unwrap_or(false);
    let ctx = GpuContext::new(&GpuOptions::default())?;
    let mut p = RegisterParams::default();
    if base { p.features = Features::Intensity; }
    if let Ok(v) = std::env::var("CONF") { p.dense.min_confidence = v.parse()?; }
    for pair in mmim::read_dataset(std::path::Path::new(&root))? {
        let f = GrayImage::load(&pair.fixed)?;
        let m = GrayImage::load(&pair.moving)?;
        let t = std::time::Instant::now();
        let ms = match_images(&ctx, &f, &m, &p)?;
        let dt = t.elapsed().as_secs_f64();
        let h = mmim::from_gt_convention(&pair.gt.homography_moving_to_fixed);
        let errs: Vec<f64> = ms.iter().map(|x| { let q = mmim::apply(&h, [x.query[0] as f64, x.query[1] as f64]); ((q[0]-x.map[0] as f64).powi(2)+(q[1]-x.map[1] as f64).powi(2)).sqrt() }).collect();
        let ok3 = errs.iter().filter(|&&e| e <= 3.0).count();
        let ok8 = errs.iter().filter(|&&e| e <= 8.0).count();
        let top: Vec<f64> = errs.iter().take(100).copied().collect();
        let ok3top = top.iter().filter(|&&e| e <= 3.0).count();
        println!("{:16} {:12} n={:5} p3={:.2} p8={:.2} top100p3={:.2} {:.2}s", pair.category, pair.name, ms.len(), ok3 as f64 / ms.len().max(1) as f64, ok8 as f64/ ms.len().max(1) as f64, ok3top as f64/top.len().max(1) as f64, dt);
    }
    Ok(())
}
