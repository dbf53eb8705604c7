//! Localizing frames against a map held in memory: no region file, no GeoTIFF paths.
//!
//! An application that already holds the ortho-photo pixels, the DSM heights and their
//! georeference (from its own tile store, a database, a download) builds a [`Region`] from
//! them, builds the [`Localizer`] once, and calls it per frame. Here the rasters are the demo
//! scene's, decoded into plain vectors with the `tiff` crate to stand for whatever the
//! application has; the frames are the demo's thermal frames with their telemetry.
//!
//! Run: `cargo run --release --example in_memory_region`

use std::fs::File;
use std::path::PathBuf;

use scc_loc::geo::query::load_queries;
use scc_loc::geo::raster::{Dsm, GeoTransform, OrthoWindow};
use scc_loc::geo::region::Region;
use scc_loc::gpu::{GpuContext, GpuOptions};
use scc_loc::imaging::load_image;
use scc_loc::pipeline::{Localizer, LocalizerConfig, QueryInput};
use tiff::decoder::{Decoder, DecodingResult};

/// The demo map's georeference (its region file's): top-left corner in UTM 49N, 0.5 m pixels.
const DEMO_CORNER: (f64, f64) = (694_800.0, 3_130_700.0);
/// Pixel size of the demo ortho and DSM, metres.
const DEMO_RES_M: f64 = 0.5;
/// EPSG code of WGS84 / UTM zone 49N, the demo's CRS.
const DEMO_EPSG: u32 = 32649;
/// The position prior's offset from the true position, metres east and north: a GPS-denied
/// prior is only roughly right.
const PRIOR_OFFSET_M: (f64, f64) = (30.0, -20.0);

/// Pixels of a single-image TIFF as (width, height, samples).
fn decode(path: &PathBuf) -> anyhow::Result<(usize, usize, DecodingResult)> {
    let mut d = Decoder::new(File::open(path)?)?;
    let (w, h) = d.dimensions()?;
    Ok((w as usize, h as usize, d.read_image()?))
}

fn main() -> anyhow::Result<()> {
    let demo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("demo/scene");
    let maps = demo.join("Data/Reference_map/demo");

    // 1. The rasters, in memory: RGB8 ortho pixels and f32 DSM heights (NaN = no data).
    let (w, h, DecodingResult::U8(rgb)) = decode(&maps.join("ref.tif"))? else { anyhow::bail!("the demo ortho is not 8-bit") };
    let (dw, dh, DecodingResult::F32(heights)) = decode(&maps.join("dsm.tif"))? else { anyhow::bail!("the demo DSM is not f32") };
    let georef = GeoTransform { x0: DEMO_CORNER.0, y0: DEMO_CORNER.1, res: DEMO_RES_M };
    let ortho = OrthoWindow::from_u8(w, h, 3, &rgb)?;
    let dsm = Dsm::new(georef, dw, dh, heights)?;
    let region = Region::from_rasters("demo", ortho, georef, dsm, DEMO_EPSG)?;
    println!("region: {}×{} px map in EPSG:{}, {}×{} px DSM", region.ref_size.0, region.ref_size.1, region.crs.epsg(), region.dsm_size.0, region.dsm_size.1);

    // 2. The localizer, once: the GPU context and the configuration (weight-free defaults).
    let ctx = GpuContext::new(&GpuOptions::default())?;
    let loc = Localizer::new(&ctx, LocalizerConfig::default(), None)?;

    // 3. Per frame: the image, its telemetry and a position prior (here the demo's metadata,
    //    with the prior moved off the true position).
    for q in load_queries(&demo, "test", "demo")? {
        let q = q?;
        let image = load_image(&q.image_path)?;
        let (te, tn) = region.from_wgs84(q.meta.lat, q.meta.lon)?;
        let prior = (te + PRIOR_OFFSET_M.0, tn + PRIOR_OFFSET_M.1);
        let l = loc.localize(&region, &QueryInput { name: q.meta.name.clone(), image, meta: q.meta.clone(), prior }, false);
        match (&l.position, &l.error) {
            (Some(p), _) => println!(
                "{}: lat {:.7} lon {:.7} (E {:.1} N {:.1}), alt {:.1} m, reliability {:.3}, {:.2} m from the metadata position, {:.1} s",
                q.meta.name,
                p.lat,
                p.lon,
                p.e,
                p.n,
                p.alt,
                l.reliability.unwrap_or(f64::NAN),
                (p.e - te).hypot(p.n - tn),
                l.time_s
            ),
            (None, Some(e)) => println!("{}: failed: {e}", q.meta.name),
            (None, None) => println!("{}: no estimate", q.meta.name),
        }
    }
    Ok(())
}
