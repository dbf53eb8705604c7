// Weight-free retrieval on synthetic queries from the remote-sensing mmim pairs: share of
// queries with a top-5 candidate within 20 m (40 px at an assumed 0.5 m/px).
use scc_loc::gpu::{GpuContext, GpuOptions};
use scc_loc::matching::image::GrayImage;
use scc_loc::matching::mmim;
use scc_loc::retrieval::template_search::{retrieve, RetrievalParams};
use scc_loc::retrieval::synthetic::{make_query, PriorErrors};
use scc_loc::util::rng::Rng;

fn main() -> anyhow::Result<()> {
    let root = std::env::args().nth(1).unwrap_or("../shared/data/mmim".into());
    let per_pair: usize = std::env::args().nth(2).map(|s| s.parse().unwrap()).unwrap_or(3);
    let size: usize = std::env::args().nth(3).map(|s| s.parse().unwrap()).unwrap_or(200);
    let tol_px = 40.0f32;
    let ctx = GpuContext::new(&GpuOptions::default())?;
    let p = RetrievalParams::default();
    let mut rng = Rng::new(20261213);
    let (mut n, mut hit1, mut hit5) = (0, 0, 0);
    let mut secs = Vec::new();
    for pair in mmim::read_dataset(std::path::Path::new(&root))? {
        if pair.category == "VIS_IR" { continue; }
        let f = GrayImage::load(&pair.fixed)?;
        let m = GrayImage::load(&pair.moving)?;
        let h = mmim::from_gt_convention(&pair.gt.homography_moving_to_fixed);
        for _ in 0..per_pair {
            let Some(q) = make_query(&m, [f.w, f.h], &h, size, &PriorErrors::default(), &mut rng) else { continue };
            let t = std::time::Instant::now();
            let r = retrieve(&ctx, &q.image, &f, &p)?;
            secs.push(t.elapsed().as_secs_f64());
            let d: Vec<f32> = r.candidates.iter().map(|c| (c.position[0] - q.truth[0]).hypot(c.position[1] - q.truth[1])).collect();
            n += 1;
            if d.first().is_some_and(|&x| x <= tol_px) { hit1 += 1; }
            if d.iter().any(|&x| x <= tol_px) { hit5 += 1; }
            let c0 = r.candidates[0];
            println!("{:16} {:6} err θ {:+6.1}° s {:.3} | top1 d {:7.1}px θ {:+5.1} s {:.2} z {:.2} | best-of-5 d {:7.1} {:.2}s", pair.category, pair.name, q.heading_error_deg, q.scale_error, d[0], c0.heading_offset_deg, c0.scale, c0.score, d.iter().cloned().fold(f32::MAX, f32::min), secs.last().unwrap());
        }
    }
    secs.sort_by(|a, b| a.total_cmp(b));
    println!("queries {n}: top-1 within {tol_px} px {:.1}%, top-5 {:.1}%, median {:.2} s/query", 100.0 * hit1 as f64 / n as f64, 100.0 * hit5 as f64 / n as f64, secs[secs.len() / 2]);
    Ok(())
}
