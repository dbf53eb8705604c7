use scc_loc::gpu::{structural, GpuContext, GpuOptions, Tensor};
use scc_loc::matching::image::GrayImage;
use scc_loc::matching::register::{features_of, RegisterParams};
use scc_loc::matching::{DenseCorrelationMatcher, Matcher};
fn main() -> anyhow::Result<()> {
    let ctx = GpuContext::new(&GpuOptions::default())?;
    let f = GrayImage::load(std::path::Path::new("/work/shared/data/mmim/Map_Optical/MO3/fixed.png"))?;
    let m = GrayImage::load(std::path::Path::new("/work/shared/data/mmim/Map_Optical/MO3/moving.png"))?;
    let p = RegisterParams::default();
    for it in 0..2 {
        let t = std::time::Instant::now();
        let st = f.standardized();
        let ti = Tensor::from_f32(&ctx, "i", &[st.h, st.w], &st.data)?;
        println!("load+std {:.3}", t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        let g = structural::gradient_bins(&ctx, &ti, 9)?; ctx.wait("x")?;
        println!("grad {:.3}", t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        let b = structural::blur(&ctx, &g, 2.0)?; ctx.wait("x")?;
        println!("blur {:.3}", t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        let o = structural::orient_norm(&ctx, &b, true, 0.05)?; ctx.wait("x")?;
        println!("on {:.3}", t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        let s = structural::stack(&ctx, &o, 1, 2)?; ctx.wait("x")?;
        println!("stack full {:.3}", t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        let _n = structural::l2norm(&ctx, &s, true, 1e-6)?; ctx.wait("x")?;
        println!("l2 full {:.3}", t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        let (fi, _) = features_of(&ctx, &f, &p)?; ctx.wait("x")?;
        let (mi, _) = features_of(&ctx, &m, &p)?; ctx.wait("x")?;
        println!("features x2 {:.3} (it {it})", t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        let mm = DenseCorrelationMatcher::default().match_pair(&ctx, &mi, &fi)?;
        println!("match {:.3} n={}", t.elapsed().as_secs_f64(), mm.len());
    }
    Ok(())
}
