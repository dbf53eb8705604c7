// Weight-free retrieval (retrieval::structural, the pipeline's) on synthetic queries from the
// remote-sensing mmim pairs with heading ±10°, pitch ±3°, height ±5 % prior errors: share of
// queries with a top-5 candidate within 20 m (40 px at an assumed 0.5 m/px).
//   cargo run --release --example wfree_retrieval -- data/mmim 3 200
use scc_loc::gpu::{GpuContext, GpuOptions};
use scc_loc::imaging::GrayImage;
use scc_loc::matching::mmim;
use scc_loc::retrieval::structural::{describe_canvas, retrieve, upload_standardised, StructuralRetrievalParams};
use scc_loc::retrieval::synthetic::{make_query, PriorErrors};
use scc_loc::util::rng::Rng;

fn main() -> anyhow::Result<()> {
    let root = std::env::args().nth(1).unwrap_or("data/mmim".into());
    let per_pair: usize = std::env::args().nth(2).map(|s| s.parse()).transpose()?.unwrap_or(3);
    let size: usize = std::env::args().nth(3).map(|s| s.parse()).transpose()?.unwrap_or(200);
    let tol_px = 40.0f64;
    let ctx = GpuContext::new(&GpuOptions::default())?;
    let p = StructuralRetrievalParams::default();
    let mut rng = Rng::new(20261213);
    let (mut n, mut hit1, mut hit5) = (0, 0, 0);
    let mut secs = Vec::new();
    for pair in mmim::read_dataset(std::path::Path::new(&root))? {
        if pair.category == "VIS_IR" {
            continue;
        }
        let f = GrayImage::load(&pair.fixed)?;
        let m = GrayImage::load(&pair.moving)?;
        let h = mmim::from_gt_convention(&pair.gt.homography_moving_to_fixed);
        let (fg, fv) = upload_standardised(&ctx, "fixed", f.w, f.h, &f.data, None)?;
        let desc = describe_canvas(&ctx, &fg, &fv, &p)?;
        for _ in 0..per_pair {
            let Some(q) = make_query(&m, [f.w, f.h], &h, size, &PriorErrors::default(), &mut rng) else { continue };
            let t = std::time::Instant::now();
            let (qg, _) = upload_standardised(&ctx, "query", q.image.w, q.image.h, &q.image.data, None)?;
            let r = retrieve(&ctx, &desc, &qg, None, 1.0, size as f64, 5, &p)?;
            secs.push(t.elapsed().as_secs_f64());
            let d: Vec<f64> = r.candidates.iter().map(|c| (c.centre[0] - q.truth[0] as f64).hypot(c.centre[1] - q.truth[1] as f64)).collect();
            n += 1;
            hit1 += d.first().is_some_and(|&x| x <= tol_px) as usize;
            hit5 += d.iter().any(|&x| x <= tol_px) as usize;
            if let Some(c0) = r.candidates.first() {
                println!(
                    "{:16} {:6} err θ {:+6.1}° s {:.3} | top1 d {:7.1}px θ {:+5.1} s {:.2} z {:.2} | best-of-5 d {:7.1} {:.2}s",
                    pair.category,
                    pair.name,
                    q.heading_error_deg,
                    q.scale_error,
                    d[0],
                    c0.heading_offset_deg,
                    c0.scale,
                    c0.score,
                    d.iter().cloned().fold(f64::MAX, f64::min),
                    secs.last().copied().unwrap_or(0.0)
                );
            }
        }
    }
    secs.sort_by(|a, b| a.total_cmp(b));
    println!(
        "queries {n}: top-1 within {tol_px} px {:.1}%, top-5 {:.1}%, median {:.2} s/query",
        100.0 * hit1 as f64 / n.max(1) as f64,
        100.0 * hit5 as f64 / n.max(1) as f64,
        secs.get(secs.len() / 2).copied().unwrap_or(0.0)
    );
    Ok(())
}
