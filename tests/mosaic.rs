//! Large regions: the streaming tiled GeoTIFF writer (Deflate, predictors, BigTIFF) read back
//! window by window against in-memory references, the reader decoding only the tiles a window
//! touches whatever the file's size, and `sccloc simulate --mosaic` writing a tiled, compressed
//! region whose pixels match the mosaic's own and on which `sccloc eval` localizes.

#[path = "common/mod.rs"]
mod common;

use std::path::{Path, PathBuf};

use scc_loc::geo::raster::{GeoTransform, RasterData, RasterFile};
use scc_loc::geo::region::Region;
use scc_loc::geo::tiff_write::{BigTiff, TiledGeoTiffWriter, TiledKind, TiledOptions, COMPRESSION_DEFLATE};
use scc_loc::geo::utm::UtmZone;
use scc_loc::sim::mosaic::{Mosaic, MosaicParams};
use scc_loc::sim::{pair_images, synthetic_dsm_grid, SyntheticTerrain, TerrainParams};
use scc_loc::util::rng::Rng;

fn scratch(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("mosaic-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const ZONE: UtmZone = UtmZone { zone: 49, north: true };
const T: GeoTransform = GeoTransform { x0: 694_800.0, y0: 3_130_700.0, res: 0.5 };

/// Writes `data` (`samples` per pixel, row-major) through the tiled writer, one row of tiles at
/// a time as the simulator does.
fn write_tiled(path: &Path, w: usize, h: usize, kind: TiledKind, data: &Reference, opts: TiledOptions) -> scc_loc::geo::tiff_write::TiledSummary {
    let mut wr = TiledGeoTiffWriter::create(path, w as u32, h as u32, kind, &T, ZONE, opts).unwrap();
    let s = kind.samples();
    for ty in 0..wr.tile_rows() {
        let r0 = (ty * opts.tile_px) as usize;
        let r1 = r0 + wr.rows_in(ty) as usize;
        match data {
            Reference::U8(v) => wr.write_tile_row(RasterData::Rgb8(&v[r0 * w * s..r1 * w * s])).unwrap(),
            Reference::F32(v) => wr.write_tile_row(RasterData::F32(&v[r0 * w..r1 * w])).unwrap(),
        }
    }
    wr.finish().unwrap()
}

enum Reference {
    U8(Vec<u8>),
    F32(Vec<f32>),
}

impl Reference {
    /// Sample k of pixel (c, r), or NaN outside the `w × h` raster.
    fn at(&self, w: usize, h: usize, s: usize, c: i64, r: i64, k: usize) -> f32 {
        if c < 0 || r < 0 || c >= w as i64 || r >= h as i64 {
            return f32::NAN;
        }
        let i = (r as usize * w + c as usize) * s + k;
        match self {
            Self::U8(v) => v[i] as f32,
            Self::F32(v) => v[i],
        }
    }
}

/// Tiles of side `t` that the window (col, row, width, height) touches inside a `w × h` raster.
fn touched(w: usize, h: usize, t: usize, win: (i64, i64, usize, usize)) -> u64 {
    let (c0, r0) = (win.0.max(0), win.1.max(0));
    let (c1, r1) = ((win.0 + win.2 as i64).min(w as i64), (win.1 + win.3 as i64).min(h as i64));
    if c0 >= c1 || r0 >= r1 {
        return 0;
    }
    let span = |a: i64, b: i64| ((b - 1) / t as i64 - a / t as i64 + 1) as u64;
    span(c0, c1) * span(r0, r1)
}

fn check_windows(path: &Path, w: usize, h: usize, s: usize, reference: &Reference, tile: usize, windows: &[(i64, i64, usize, usize)]) {
    let mut f = RasterFile::open(path).unwrap();
    for &win in windows {
        let before = f.chunks_decoded();
        let got = f.read_window(win.0, win.1, win.2, win.3).unwrap();
        assert_eq!(f.chunks_decoded() - before, touched(w, h, tile, win), "{}: tiles decoded for window {win:?}", path.display());
        let n = win.2 * win.3;
        for k in 0..s {
            for y in 0..win.3 {
                for x in 0..win.2 {
                    let want = reference.at(w, h, s, win.0 + x as i64, win.1 + y as i64, k);
                    let g = got.data[k * n + y * win.2 + x];
                    assert!(g == want || (g.is_nan() && want.is_nan()), "{}: band {k} pixel ({x}, {y}) of window {win:?}: {g} vs {want}", path.display());
                }
            }
        }
    }
}

/// The TIFF tags that make a file tiled and compressed, read through the `tiff` crate.
fn layout(path: &Path) -> (tiff::decoder::ChunkType, (u32, u32), u16, u16) {
    use tiff::tags::Tag;
    let mut d = tiff::decoder::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap())).unwrap();
    let comp = d.find_tag_unsigned::<u16>(Tag::Compression).unwrap().unwrap();
    let pred = d.find_tag_unsigned::<u16>(Tag::Predictor).unwrap().unwrap_or(1);
    (d.get_chunk_type(), d.chunk_dimensions(), comp, pred)
}

#[test]
fn tiled_writer_reads_back_by_window_and_decodes_only_touched_tiles() {
    let mut r = common::rng("tiled_writer");
    let dir = scratch("writer");
    let tile = 16usize;
    let opts = TiledOptions { tile_px: tile as u32, nodata: Some(f64::NAN), ..TiledOptions::default() };
    // Sizes that are not multiples of the tile: edge tiles are padded.
    let (w, h) = (77usize, 53usize);
    // A smooth DSM with a no-data hole, and random RGB.
    let dsm: Vec<f32> = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            if (30..34).contains(&(i % w)) && (20..23).contains(&(i / w)) {
                f32::NAN
            } else {
                60.0 + 0.37 * x - 0.11 * y + r.uniform_f32(-0.01, 0.01)
            }
        })
        .collect();
    let rgb: Vec<u8> = (0..w * h * 3).map(|_| r.below(256) as u8).collect();
    let dsm = Reference::F32(dsm);
    let rgb = Reference::U8(rgb);
    let windows = [(0, 0, w, h), (20, 5, 10, 10), (10, 10, 30, 30), (-7, -3, 20, 12), (70, 45, 20, 20), (100, 100, 4, 4), (31, 19, 5, 5)];

    let p = dir.join("dsm.tif");
    let s = write_tiled(&p, w, h, TiledKind::F32, &dsm, opts);
    assert_eq!(s.tiles, (5, 4));
    assert!(!s.bigtiff);
    assert_eq!(layout(&p), (tiff::decoder::ChunkType::Tile, (16, 16), COMPRESSION_DEFLATE, 3));
    let f = RasterFile::open(&p).unwrap();
    let info = f.info();
    assert_eq!((info.width, info.height, info.samples), (w as u32, h as u32, 1));
    assert_eq!(info.transform, Some(T));
    assert_eq!(info.zone, Some(ZONE));
    assert!(info.nodata.is_some_and(|v| v.is_nan()));
    check_windows(&p, w, h, 1, &dsm, tile, &windows);

    let p = dir.join("ref.tif");
    let s = write_tiled(&p, w, h, TiledKind::Rgb8, &rgb, TiledOptions { nodata: None, ..opts });
    assert!(s.file_bytes > 0);
    assert_eq!(layout(&p), (tiff::decoder::ChunkType::Tile, (16, 16), COMPRESSION_DEFLATE, 2));
    check_windows(&p, w, h, 3, &rgb, tile, &windows);

    // BigTIFF on request: the same pixels.
    let p = dir.join("big.tif");
    let s = write_tiled(&p, w, h, TiledKind::Rgb8, &rgb, TiledOptions { bigtiff: BigTiff::Always, nodata: None, ..opts });
    assert!(s.bigtiff);
    let head = std::fs::read(&p).unwrap();
    assert_eq!(&head[..4], &[b'I', b'I', 43, 0]);
    check_windows(&p, w, h, 3, &rgb, tile, &windows);

    // A window costs the tiles it touches, not the file: the same window of a file 16 times
    // the size decodes as many tiles.
    let (bw, bh) = (w * 4, h * 4);
    let big: Vec<f32> = (0..bw * bh).map(|i| (i % 9973) as f32).collect();
    let big = Reference::F32(big);
    let p = dir.join("large.tif");
    write_tiled(&p, bw, bh, TiledKind::F32, &big, opts);
    check_windows(&p, bw, bh, 1, &big, tile, &windows[1..4]);
    let mut small = RasterFile::open(&dir.join("dsm.tif")).unwrap();
    let mut large = RasterFile::open(&p).unwrap();
    small.read_window(10, 10, 30, 30).unwrap();
    large.read_window(10, 10, 30, 30).unwrap();
    assert_eq!(small.chunks_decoded(), large.chunks_decoded());
    assert_eq!(large.chunks_decoded(), 9);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn tiled_writer_rejects_bad_input_with_clear_errors() {
    let dir = scratch("writer-bad");
    let p = dir.join("x.tif");
    let opts = TiledOptions { tile_px: 16, ..TiledOptions::default() };
    let e = TiledGeoTiffWriter::create(&p, 40, 40, TiledKind::F32, &T, ZONE, TiledOptions { tile_px: 10, ..opts }).err().unwrap().to_string();
    assert!(e.contains("tile side") && e.contains("16"), "{e}");
    let e = TiledGeoTiffWriter::create(&p, 0, 40, TiledKind::F32, &T, ZONE, opts).err().unwrap().to_string();
    assert!(e.contains("size"), "{e}");
    let mut w = TiledGeoTiffWriter::create(&p, 40, 40, TiledKind::F32, &T, ZONE, opts).unwrap();
    let e = w.write_tile_row(RasterData::F32(&[0.0; 10])).unwrap_err().to_string();
    assert!(e.contains("640 samples"), "{e}");
    let e = w.write_tile_row(RasterData::Rgb8(&[0; 640 * 3])).unwrap_err().to_string();
    assert!(e.contains("F32") && e.contains("Rgb8"), "{e}");
    w.write_tile_row(RasterData::F32(&[1.0; 640])).unwrap();
    let e = w.finish().unwrap_err().to_string();
    assert!(e.contains("rows of tiles written"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn simulate_mosaic_writes_a_tiled_region_that_reads_back_and_localizes() {
    let dir = scratch("region");
    let root = dir.join("scene");
    let pairs = [common::mmim_pair("DayNight/DN1"), common::mmim_pair("DayNight/DN3")];
    // 1 km × 1 km at 0.5 m/px (2000 × 2000 px) in 64-px tiles; two queries anywhere in it.
    let (size_m, gsd, tile, seed) = (1000.0, 0.5, 64u32, 3u64);
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_sccloc"));
    cmd.args(["simulate", "--mosaic", "--region", "big", "--queries", "2", "--pitch=-90,-75", "--seed", "3", "--tiff-tile", "64"]);
    cmd.args(["--region-size-m", "1000", "--gsd", "0.5", "--out"]).arg(&root);
    for p in &pairs {
        cmd.arg("--pair").arg(p);
    }
    let out = cmd.output().expect("run sccloc simulate --mosaic");
    eprintln!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "sccloc simulate --mosaic failed");

    let region = Region::load(&root, "big").unwrap();
    assert_eq!(region.ref_size, (2000, 2000));
    assert_eq!(region.dsm_size, (2000, 2000));
    for p in [&region.ref_path, &region.dsm_path] {
        let (chunk, dims, comp, _) = layout(p);
        assert_eq!((chunk, dims, comp), (tiff::decoder::ChunkType::Tile, (tile, tile), COMPRESSION_DEFLATE), "{}", p.display());
    }
    // The file's pixels are the mosaic's, window by window (the mosaic rebuilt in memory from
    // the same pairs and seed), and the DSM the terrain's.
    let images = pairs.iter().map(|p| pair_images(p).unwrap()).collect();
    let terrain_p = TerrainParams { seed, res_m: gsd, ..TerrainParams::default() };
    let mp = MosaicParams { region_size_m: size_m, gsd_m: gsd, terrain: terrain_p, seed, ..MosaicParams::default() };
    let m = Mosaic::new(images, &mp).unwrap();
    let mut rng = Rng::new(5);
    let mut ortho = region.open_ortho().unwrap();
    let mut dsm = region.open_dsm().unwrap();
    let terrain = SyntheticTerrain::new(&m.transform(), m.width(), m.height(), &terrain_p);
    let (dt, _, _) = synthetic_dsm_grid(&m.transform(), m.width(), m.height(), gsd);
    for _ in 0..4 {
        let (c, r, ww, wh) = (rng.below(1900) as i64, rng.below(1900) as i64, 37 + rng.below(60), 29 + rng.below(60));
        let before = ortho.chunks_decoded();
        let win = ortho.read_window(c, r, ww, wh).unwrap();
        assert_eq!(ortho.chunks_decoded() - before, touched(2000, 2000, tile as usize, (c, r, ww, wh)));
        let n = ww * wh;
        for y in 0..wh {
            for x in 0..ww {
                let want = m.rgb_at(c as usize + x, r as usize + y);
                let got: Vec<f32> = (0..3).map(|k| win.data[k * n + y * ww + x]).collect();
                assert_eq!(got, want.iter().map(|&v| v as f32).collect::<Vec<_>>(), "ortho pixel ({}, {})", c as usize + x, r as usize + y);
            }
        }
        let dwin = dsm.read_window(c, r, ww, wh).unwrap();
        for y in 0..wh {
            for x in 0..ww {
                let (e, nn) = dt.pixel_to_utm((c as usize + x) as f64 + 0.5, (r as usize + y) as f64 + 0.5);
                assert_eq!(dwin.data[y * ww + x], terrain.height_at(e, nn), "dsm pixel ({}, {})", c as usize + x, r as usize + y);
            }
        }
    }
    // Queries spread over the region, not piled at its corner.
    let truth = scc_loc::sim::load_truth(&root.join("GroundTruth/test_big.json")).unwrap();
    assert_eq!(truth.len(), 2);
    for t in &truth {
        let (x, y) = region.utm_to_map_pixel(t.view_centre_e, t.view_centre_n);
        assert!(region.contains_map_pixel(x, y), "{}: view centre ({x}, {y}) off the map", t.name);
    }

    // `sccloc eval` on it localizes (weight-free pipeline, the authors' ±120 m prior).
    let eval_out = dir.join("eval");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_sccloc"))
        .args(["eval", "--quiet", "--root"])
        .arg(&root)
        .args(["--region", "big", "--out"])
        .arg(&eval_out)
        .status()
        .expect("run sccloc eval");
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(eval_out.join("summary.json")).unwrap()).unwrap();
    eprintln!("{}", serde_json::to_string_pretty(&s).unwrap());
    assert!(status.success(), "sccloc eval failed: {status}");
    assert_eq!(s["n_queries"].as_u64(), Some(2));
    assert_eq!(s["failures"].as_u64(), Some(0));
    // Measured on this region: both queries retrieved within the top 3, one localized to about
    // a metre, the other lost at the pose stage (346 m).
    assert!(s["recall_at"]["5"].as_f64().unwrap() >= 99.0, "Recall@5 {}", s["recall_at"]["5"]);
    assert!(s["acc_at_5"].as_f64().unwrap() >= 50.0, "Acc@5 {}", s["acc_at_5"]);
    let _ = std::fs::remove_dir_all(&dir);
}
