//! Scene simulator: builds a dataset in exactly the authors' layout (docs/architecture.md §6) from
//! an optical ortho-photo and a co-registered image of another modality, plus a DSM (given, or a
//! smooth synthetic terrain), and renders query frames at random or given poses with the pinhole
//! model and ray casting against the DSM.
//!
//! What the camera sees is the other modality warped into the map frame (for an mmim pair: the
//! non-optical side through the pair's homography). Query pixels whose ground point the other
//! modality does not cover, or whose ray misses the DSM, are filled with the mean intensity of
//! the covered part of the other modality: a flat, texture-free value that adds no false
//! structure for a matcher to lock onto.
//!
//! Georeference of an mmim pair (they carry none): [`SIM_MAP_RES_M`] = 0.5 m/px, UTM zone 49N,
//! top-left corner at E [`SIM_ORIGIN_E`], N [`SIM_ORIGIN_N`] (near the authors' Changsha map).
//! Telemetry errors: the metadata's yaw, pitch and rel_height/abs_height differ from the truth by
//! uniform errors of the configured half-widths; lat/lon stay the truth (as in the authors'
//! metadata); the true pose goes to a separate ground-truth file.

pub mod mosaic;

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector3};

use crate::geo::camera::{intersect_dsm, Camera, Intrinsics, Pose, RayCastParams};
use crate::geo::error::{GeoError, GeoResult};
use crate::geo::query::{write_metadata_csv, QueryMeta, METADATA_DIR, QUERY_DIR, QUERY_MODALITY};
use crate::geo::raster::{write_geotiff, Dsm, GeoTransform, RasterData, RasterFile};
use crate::geo::region::REGIONS_DIR;
use crate::geo::utm::{utm_to_wgs84, UtmZone};
use crate::util::rng::Rng;

/// Map resolution given to mmim images, metres per pixel (their scenes are aerial views of a
/// few hundred metres; 0.5 m/px is a typical satellite ortho resolution).
pub const SIM_MAP_RES_M: f64 = 0.5;
/// Easting of the simulated map's top-left corner, metres (UTM 49N, near the authors' map).
pub const SIM_ORIGIN_E: f64 = 694_800.0;
/// Northing of the simulated map's top-left corner, metres.
pub const SIM_ORIGIN_N: f64 = 3_130_700.0;
/// UTM zone of the simulated map.
pub const SIM_ZONE: UtmZone = UtmZone { zone: 49, north: true };
/// Folder of the ground-truth files under the dataset root (apart from the metadata).
pub const TRUTH_DIR: &str = "GroundTruth";
/// Rows per strip of the written GeoTIFFs (small strips keep window reads cheap).
pub const ROWS_PER_STRIP: u32 = 16;
/// JPEG quality of the query frames.
pub const JPEG_QUALITY: u8 = 95;

/// A scene: the map (optical), the other modality in the map frame, and the DSM.
#[derive(Clone, Debug)]
pub struct Scene {
    /// Map width, pixels.
    pub width: usize,
    /// Map height, pixels.
    pub height: usize,
    /// Optical map, RGB interleaved, 8-bit.
    pub map_rgb: Vec<u8>,
    /// Other modality in the map frame, grey 0..255, row-major.
    pub other: Vec<f32>,
    /// Whether the other modality covers each map pixel.
    pub covered: Vec<bool>,
    /// Map georeference.
    pub transform: GeoTransform,
    /// UTM zone.
    pub zone: UtmZone,
    /// DSM (its own georeference; covers the map).
    pub dsm: Dsm,
}

/// Smooth synthetic terrain: a base height plus a few long-wavelength sinusoids and one hill.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct TerrainParams {
    /// Base height, metres.
    pub base_m: f64,
    /// Peak-to-peak relief, metres (about).
    pub relief_m: f64,
    /// Shortest wavelength, metres (keeps the surface smooth at the map's scale).
    pub min_wavelength_m: f64,
    /// DSM resolution, metres per cell.
    pub res_m: f64,
    /// Seed of the phases and directions.
    pub seed: u64,
}

impl Default for TerrainParams {
    fn default() -> Self {
        // 60 m base, 20 m relief, wavelengths ≥ 120 m: rolling hills; DSM at the map's 0.5 m.
        Self { base_m: 60.0, relief_m: 20.0, min_wavelength_m: 120.0, res_m: SIM_MAP_RES_M, seed: 7 }
    }
}

/// The smooth synthetic terrain of [`TerrainParams`] over a map extent, as a function of UTM
/// position: four long-wavelength sinusoids and one Gaussian hill near the extent's middle.
/// Evaluated point by point, so a DSM of any size can be streamed row by row.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticTerrain {
    /// Map georeference the phases are relative to (its top-left corner).
    origin: (f64, f64),
    /// (k_e, k_n, phase, amplitude) of each sinusoid: wave numbers in rad/m.
    waves: Vec<(f64, f64, f64, f64)>,
    /// Sum of the amplitudes plus the hill's (the normaliser of the relief).
    wsum: f64,
    /// Hill centre, UTM metres.
    hill: (f64, f64),
    /// Hill standard deviation, metres.
    sigma: f64,
    /// Base height and relief, metres.
    base_m: f64,
    relief_m: f64,
}

impl SyntheticTerrain {
    /// The terrain for the map window `t` × (`width`, `height`) pixels.
    pub fn new(t: &GeoTransform, width: usize, height: usize, p: &TerrainParams) -> Self {
        let mut r = Rng::new(p.seed);
        let waves: Vec<(f64, f64, f64, f64)> = (0..4)
            .map(|_| {
                let th = r.uniform(0.0, std::f64::consts::TAU);
                let lam = p.min_wavelength_m * r.uniform(1.0, 3.0);
                (th.cos() * std::f64::consts::TAU / lam, th.sin() * std::f64::consts::TAU / lam, r.uniform(0.0, std::f64::consts::TAU), r.uniform(0.5, 1.0))
            })
            .collect();
        let wsum: f64 = waves.iter().map(|w| w.3).sum::<f64>() + 1.0;
        let (ext_e, ext_n) = (width as f64 * t.res, height as f64 * t.res);
        let hill = (t.x0 + ext_e * r.uniform(0.3, 0.7), t.y0 - ext_n * r.uniform(0.3, 0.7));
        let sigma = ext_e.max(ext_n) * 0.2;
        Self { origin: (t.x0, t.y0), waves, wsum, hill, sigma, base_m: p.base_m, relief_m: p.relief_m }
    }

    /// Height at UTM (E, N), metres.
    pub fn height_at(&self, e: f64, n: f64) -> f32 {
        let (x, y) = (e - self.origin.0, n - self.origin.1);
        let mut h = 0.0;
        for &(kx, ky, ph, a) in &self.waves {
            h += a * (kx * x + ky * y + ph).sin();
        }
        let (hx, hy, sigma) = (self.hill.0, self.hill.1, self.sigma);
        h += (-((e - hx).powi(2) + (n - hy).powi(2)) / (2.0 * sigma * sigma)).exp() * 2.0 - 1.0;
        (self.base_m + 0.5 * self.relief_m * h / self.wsum) as f32
    }
}

/// The DSM grid of a synthetic terrain over the map window `t` × (`width`, `height`) pixels:
/// cells of `res_m` from the map's top-left corner, (columns, rows) enough to cover the map.
pub fn synthetic_dsm_grid(t: &GeoTransform, width: usize, height: usize, res_m: f64) -> (GeoTransform, usize, usize) {
    let (ext_e, ext_n) = (width as f64 * t.res, height as f64 * t.res);
    let dw = (ext_e / res_m).ceil() as usize;
    let dh = (ext_n / res_m).ceil() as usize;
    (GeoTransform { x0: t.x0, y0: t.y0, res: res_m }, dw, dh)
}

/// Builds a synthetic DSM covering the map window `t` × (`width`, `height`) pixels.
pub fn synthetic_dsm(t: &GeoTransform, width: usize, height: usize, p: &TerrainParams) -> Dsm {
    let terrain = SyntheticTerrain::new(t, width, height, p);
    let (dt, dw, dh) = synthetic_dsm_grid(t, width, height, p.res_m);
    let mut data = vec![0.0f32; dw * dh];
    for row in 0..dh {
        for col in 0..dw {
            let (e, n) = dt.pixel_to_utm(col as f64 + 0.5, row as f64 + 0.5);
            data[row * dw + col] = terrain.height_at(e, n);
        }
    }
    Dsm { transform: dt, width: dw, height: dh, data }
}

/// Where the scene's DSM comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum DsmSource {
    /// Smooth synthetic terrain.
    Synthetic(TerrainParams),
    /// A DSM GeoTIFF co-registered with the map (see [`load_dsm_for_scene`]).
    File(PathBuf),
}

/// The mmim pair's ground truth (only what the simulator needs).
#[derive(serde::Deserialize)]
struct PairGt {
    homography_moving_to_fixed: [[f64; 3]; 3],
    fixed_modality: String,
    moving_modality: String,
}

fn is_optical(modality: &str) -> bool {
    let m = modality.to_ascii_lowercase();
    m.contains("optical") || m.contains("visible")
}

fn load_rgb(path: &Path) -> GeoResult<(usize, usize, Vec<u8>)> {
    let img = image::open(path).map_err(|e| GeoError::Parse { path: path.into(), message: e.to_string() })?.to_rgb8();
    Ok((img.width() as usize, img.height() as usize, img.into_raw()))
}

fn grey(rgb: &[u8]) -> Vec<f32> {
    rgb.chunks_exact(3).map(|p| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32).collect()
}

/// Bilinear sample of a grey image at a continuous position; `None` outside the pixel-centre hull
/// extended by half a pixel (so edge pixels are covered).
fn sample_grey(img: &[f32], w: usize, h: usize, x: f64, y: f64) -> Option<f32> {
    if !(x >= 0.0 && y >= 0.0 && x <= w as f64 && y <= h as f64) {
        return None;
    }
    let u = (x - 0.5).clamp(0.0, (w - 1) as f64);
    let v = (y - 0.5).clamp(0.0, (h - 1) as f64);
    let (c, r) = (u.floor() as usize, v.floor() as usize);
    let (c1, r1) = ((c + 1).min(w - 1), (r + 1).min(h - 1));
    let (fu, fv) = ((u - c as f64) as f32, (v - r as f64) as f32);
    let a = img[r * w + c] * (1.0 - fu) + img[r * w + c1] * fu;
    let b = img[r1 * w + c] * (1.0 - fu) + img[r1 * w + c1] * fu;
    Some(a * (1.0 - fv) + b * fv)
}

/// The two images of an mmim pair in the map frame: the optical side (the map) and the other
/// modality warped onto it.
#[derive(Clone, Debug)]
pub struct PairImages {
    /// The pair folder.
    pub dir: PathBuf,
    /// Map width, pixels.
    pub width: usize,
    /// Map height, pixels.
    pub height: usize,
    /// Optical map, RGB interleaved, 8-bit.
    pub map_rgb: Vec<u8>,
    /// Other modality in the map frame, grey 0..255, row-major.
    pub other: Vec<f32>,
    /// Whether the other modality covers each map pixel.
    pub covered: Vec<bool>,
}

/// Reads an mmim pair folder (`fixed.png`, `moving.png`, `gt.json`): the optical side becomes
/// the map (the fixed side when both are optical), the other side is warped into the map frame
/// by the homography (0-based pixel centres in gt.json, converted to the +0.5 convention).
pub fn pair_images(dir: &Path) -> GeoResult<PairImages> {
    let gt_path = dir.join("gt.json");
    let text = std::fs::read_to_string(&gt_path).map_err(|e| GeoError::io(&gt_path, e))?;
    let gt: PairGt = serde_json::from_str(&text).map_err(|e| GeoError::Parse { path: gt_path.clone(), message: e.to_string() })?;
    let h = Matrix3::from_row_slice(&gt.homography_moving_to_fixed.concat());
    let (map_is_fixed, other_to_map) = if is_optical(&gt.fixed_modality) {
        (true, h) // moving → fixed(map)
    } else if is_optical(&gt.moving_modality) {
        (false, h.try_inverse().ok_or_else(|| GeoError::bad(gt_path.display(), "homography_moving_to_fixed", "an invertible matrix", "a singular one"))?)
    } else {
        return Err(GeoError::bad(
            gt_path.display(),
            "fixed_modality/moving_modality",
            "one optical or visible side",
            format!("{:?} / {:?}", gt.fixed_modality, gt.moving_modality),
        ));
    };
    let (map_file, other_file) = if map_is_fixed { ("fixed.png", "moving.png") } else { ("moving.png", "fixed.png") };
    let (w, hgt, map_rgb) = load_rgb(&dir.join(map_file))?;
    let (ow, oh, orgb) = load_rgb(&dir.join(other_file))?;
    let ogrey = grey(&orgb);
    let map_to_other =
        other_to_map.try_inverse().ok_or_else(|| GeoError::bad(gt_path.display(), "homography_moving_to_fixed", "an invertible matrix", "a singular one"))?;
    let mut other = vec![0.0f32; w * hgt];
    let mut covered = vec![false; w * hgt];
    for y in 0..hgt {
        for x in 0..w {
            // Map pixel centre, 0-based → other image 0-based → continuous (+0.5).
            let p = map_to_other * Vector3::new(x as f64, y as f64, 1.0);
            if p.z.abs() < 1e-12 {
                continue;
            }
            if let Some(v) = sample_grey(&ogrey, ow, oh, p.x / p.z + 0.5, p.y / p.z + 0.5) {
                other[y * w + x] = v;
                covered[y * w + x] = true;
            }
        }
    }
    Ok(PairImages { dir: dir.to_path_buf(), width: w, height: hgt, map_rgb, other, covered })
}

/// Builds a scene from an mmim pair folder (see [`pair_images`]). The map gets the
/// georeference [`SIM_ORIGIN_E`], [`SIM_ORIGIN_N`], [`SIM_MAP_RES_M`] in [`SIM_ZONE`].
pub fn scene_from_pair(dir: &Path, dsm: &DsmSource) -> GeoResult<Scene> {
    let PairImages { width: w, height: hgt, map_rgb, other, covered, .. } = pair_images(dir)?;
    let transform = GeoTransform { x0: SIM_ORIGIN_E, y0: SIM_ORIGIN_N, res: SIM_MAP_RES_M };
    let dsm = match dsm {
        DsmSource::Synthetic(t) => synthetic_dsm(&transform, w, hgt, t),
        DsmSource::File(p) => load_dsm_for_scene(p, &transform, (w, hgt))?,
    };
    Ok(Scene { width: w, height: hgt, map_rgb, other, covered, transform, zone: SIM_ZONE, dsm })
}

/// Largest map resolution [`Scene::at_map_resolution`] accepts, metres per pixel (coarser than
/// any ortho-photo a localizer is given; a larger value is a unit error).
pub const MAX_SIM_MAP_RES_M: f64 = 100.0;

impl Scene {
    /// The same scene with the map pixels `res_m` metres wide instead of [`SIM_MAP_RES_M`]
    /// (the top-left corner stays): a coarser GSD spreads a pair's few hundred pixels over a
    /// map larger than the 600 m search area. The DSM is rebuilt over the new extent from
    /// `dsm` (a synthetic terrain keeps its own cell size). An `res_m` that is not finite or not
    /// in (0, [`MAX_SIM_MAP_RES_M`]] is an error naming it.
    pub fn at_map_resolution(self, res_m: f64, dsm: &DsmSource) -> GeoResult<Scene> {
        if !(res_m.is_finite() && res_m > 0.0 && res_m <= MAX_SIM_MAP_RES_M) {
            return Err(GeoError::bad("simulator settings", "map_res_m", format!("metres per pixel in (0, {MAX_SIM_MAP_RES_M}]"), res_m));
        }
        let transform = GeoTransform { res: res_m, ..self.transform };
        let dsm = match dsm {
            DsmSource::Synthetic(t) => synthetic_dsm(&transform, self.width, self.height, t),
            DsmSource::File(p) => load_dsm_for_scene(p, &transform, (self.width, self.height))?,
        };
        Ok(Scene { transform, dsm, ..self })
    }

    /// Mean of the other modality over the pixels it covers (the fill value of the renderer).
    pub fn fill_value(&self) -> f32 {
        let (s, n) = self.other.iter().zip(&self.covered).filter(|(_, &c)| c).fold((0.0f64, 0usize), |(s, n), (&v, _)| (s + v as f64, n + 1));
        if n == 0 {
            0.0
        } else {
            (s / n as f64) as f32
        }
    }

    /// The other modality at a UTM position (bilinear), `None` where it does not cover the map.
    pub fn other_at_utm(&self, e: f64, n: f64) -> Option<f32> {
        let (x, y) = self.transform.utm_to_pixel(e, n);
        let (c, r) = (x.floor(), y.floor());
        if c < 0.0
            || r < 0.0
            || c.is_nan()
            || r.is_nan()
            || (c as usize) >= self.width
            || (r as usize) >= self.height
            || !self.covered[r as usize * self.width + c as usize]
        {
            return None;
        }
        sample_grey(&self.other, self.width, self.height, x, y)
    }

    /// Ray-casting parameters for this scene's DSM.
    pub fn ray_params(&self) -> RayCastParams {
        let max = self.dsm.range().map(|r| r.1);
        RayCastParams { step_m: 0.5 * self.dsm.transform.res, max_surface_height: max, ..RayCastParams::default() }
    }

    /// Renders the frame a camera sees: one ray per pixel centre, intersected with the DSM, the
    /// other modality sampled at the hit; uncovered pixels and misses get [`Scene::fill_value`].
    /// Returns grey 8-bit pixels, row-major.
    pub fn render(&self, cam: &Camera) -> Vec<u8> {
        let (w, h) = (cam.intrinsics.width as usize, cam.intrinsics.height as usize);
        let fill = self.fill_value();
        let params = self.ray_params();
        let height = |e: f64, n: f64| self.dsm.height_at_utm(e, n);
        let mut out = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let ray = cam.ray(x as f64 + 0.5, y as f64 + 0.5);
                let v = intersect_dsm(&ray, &height, &params).and_then(|p| self.other_at_utm(p.x, p.y)).unwrap_or(fill);
                out[y * w + x] = v.round().clamp(0.0, 255.0) as u8;
            }
        }
        out
    }
}

/// A pose to render, given by its view centre.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GivenPose {
    /// View centre (where the optical axis meets the DSM), map pixels x.
    pub target_x: f64,
    /// View centre, map pixels y.
    pub target_y: f64,
    /// Camera height above the view centre, metres.
    pub rel_height: f64,
    /// Yaw, degrees clockwise from north.
    pub yaw: f64,
    /// Pitch, degrees (−90 nadir).
    pub pitch: f64,
}

/// Image format of the query frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameFormat {
    /// `.JPG` (what the authors' `Baseline.py` globs for).
    Jpg,
    /// `.png` (lossless; the authors' code would not list these).
    Png,
}

/// Simulator settings.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct SimParams {
    /// Region name (YAML file stem and key prefix).
    pub region: String,
    /// Split (`test`, `train`, `valid`).
    pub split: String,
    /// Place folder under the region.
    pub place: String,
    /// Number of random queries (ignored when `poses` is given).
    pub queries: usize,
    /// Given poses instead of random ones.
    pub poses: Option<Vec<GivenPose>>,
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Sensor diagonal, mm.
    pub cam_size_mm: f64,
    /// Focal length, mm.
    pub focal_len_mm: f64,
    /// Range of the camera height above the view centre, metres.
    pub rel_height_m: (f64, f64),
    /// Range of the pitch, degrees.
    pub pitch_deg: (f64, f64),
    /// Range of the yaw, degrees.
    pub yaw_deg: (f64, f64),
    /// Half-width of the uniform yaw error in the metadata, degrees.
    pub yaw_error_deg: f64,
    /// Half-width of the uniform pitch error in the metadata, degrees.
    pub pitch_error_deg: f64,
    /// Half-width of the uniform height error in the metadata (rel_height and abs_height), metres.
    pub height_error_m: f64,
    /// Half-width of a further uniform height error as a share of the true height above the
    /// view centre, percent (the issue-7 robustness setting: ±5 %); added to `height_error_m`.
    pub height_error_percent: f64,
    /// Seed of poses and errors.
    pub seed: u64,
    /// Frame format.
    pub format: FrameFormat,
}

/// Pitch range the simulator renders, degrees: from nadir up to a degree below the horizon
/// (a frame at the horizon sees no ground under half its pixels).
pub const PITCH_RANGE_DEG: (f64, f64) = (-90.0, -1.0);

impl SimParams {
    /// Checks the pose ranges: each a finite `lo <= hi`, the pitch inside [`PITCH_RANGE_DEG`]
    /// and the height above the view centre positive. Out of range is an error naming the
    /// setting and the accepted range, never a silent clamp.
    pub fn validate(&self) -> GeoResult<()> {
        let what = "simulator settings";
        let text = |(a, b): (f64, f64)| format!("{a},{b}");
        for (field, r) in [("pitch_deg", self.pitch_deg), ("rel_height_m", self.rel_height_m), ("yaw_deg", self.yaw_deg)] {
            if !(r.0.is_finite() && r.1.is_finite() && r.0 <= r.1) {
                return Err(GeoError::bad(what, field, "a finite range lo,hi with lo <= hi", text(r)));
            }
        }
        let (lo, hi) = PITCH_RANGE_DEG;
        if self.pitch_deg.0 < lo || self.pitch_deg.1 > hi {
            return Err(GeoError::bad(what, "pitch_deg", format!("a range inside [{lo}, {hi}] degrees (-90 = nadir)"), text(self.pitch_deg)));
        }
        if self.rel_height_m.0 <= 0.0 {
            return Err(GeoError::bad(what, "rel_height_m", "heights above the view centre > 0 m", text(self.rel_height_m)));
        }
        Ok(())
    }
}

/// Mixed into the seed of the percent height error's per-query stream (an arbitrary constant).
const HEIGHT_PERCENT_STREAM: u64 = 0xA076_1D64_78BD_642F;

impl Default for SimParams {
    fn default() -> Self {
        Self {
            region: "sim".into(),
            split: "test".into(),
            place: "p1".into(),
            queries: 10,
            poses: None,
            // 320×256: half of the 640×512 thermal cores of DJI H20T/M30T-class payloads.
            width: 320,
            height: 256,
            // 640×512 at 12 µm: 9.83 mm diagonal; 13.5 mm lens (H20T thermal).
            cam_size_mm: 9.83,
            focal_len_mm: 13.5,
            rel_height_m: (100.0, 160.0),
            pitch_deg: (-90.0, -60.0),
            yaw_deg: (0.0, 360.0),
            yaw_error_deg: 0.0,
            pitch_error_deg: 0.0,
            height_error_m: 0.0,
            height_error_percent: 0.0,
            seed: 1,
            format: FrameFormat::Jpg,
        }
    }
}

/// The true pose of one simulated query (the ground-truth file's entries).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TruthRecord {
    /// Metadata `name` (root-relative image path).
    pub name: String,
    /// True camera latitude, degrees.
    pub lat: f64,
    /// True camera longitude, degrees.
    pub lon: f64,
    /// True camera easting, metres.
    pub easting: f64,
    /// True camera northing, metres.
    pub northing: f64,
    /// True camera height, metres (DSM datum).
    pub abs_height: f64,
    /// True height above the view centre, metres.
    pub rel_height: f64,
    /// True yaw, degrees.
    pub yaw: f64,
    /// True pitch, degrees.
    pub pitch: f64,
    /// True roll, degrees (0).
    pub roll: f64,
    /// View centre easting, metres.
    pub view_centre_e: f64,
    /// View centre northing, metres.
    pub view_centre_n: f64,
    /// View centre height, metres.
    pub view_centre_h: f64,
    /// Metadata yaw − true yaw, degrees.
    pub yaw_error: f64,
    /// Metadata pitch − true pitch, degrees.
    pub pitch_error: f64,
    /// Metadata heights − true heights, metres.
    pub height_error: f64,
}

impl TruthRecord {
    /// The true camera of this record with intrinsics `k`.
    pub fn camera(&self, k: Intrinsics) -> Camera {
        Camera { intrinsics: k, pose: Pose::from_attitude(Vector3::new(self.easting, self.northing, self.abs_height), self.yaw, self.pitch, self.roll) }
    }
}

/// What [`simulate`] wrote.
#[derive(Clone, Debug)]
pub struct SimOutput {
    /// Dataset root.
    pub root: PathBuf,
    /// The region YAML.
    pub region_yaml: PathBuf,
    /// The metadata JSON.
    pub metadata_json: PathBuf,
    /// The per-scene CSV.
    pub metadata_csv: PathBuf,
    /// The ground-truth JSON.
    pub truth_json: PathBuf,
    /// Metadata as written (with telemetry errors).
    pub metadata: Vec<QueryMeta>,
    /// True poses.
    pub truth: Vec<TruthRecord>,
}

fn io<T>(r: std::io::Result<T>, p: &Path) -> GeoResult<T> {
    r.map_err(|e| GeoError::io(p, e))
}

/// A whole dataset file, written through a temporary and a rename (never half a file).
fn write(p: &Path, bytes: &[u8]) -> GeoResult<()> {
    crate::util::fs::write_atomic(p, bytes).map_err(|e| GeoError::io(p, e.source))
}

/// Random poses tried per query before keeping one whose footprint is not fully covered (the
/// footprint test is cheap: four rays).
pub const POSE_TRIES: usize = 200;

/// Picks a random pose whose footprint lies on the covered part of the map (up to
/// [`POSE_TRIES`] tries, then the last one is kept).
fn random_pose(scene: &Scene, k: &Intrinsics, p: &SimParams, r: &mut Rng) -> (Vector3<f64>, f64, f64, f64, Vector3<f64>) {
    let params = scene.ray_params();
    let height = |e: f64, n: f64| scene.dsm.height_at_utm(e, n);
    let mut last = None;
    for _ in 0..POSE_TRIES {
        let yaw = r.uniform(p.yaw_deg.0, p.yaw_deg.1).rem_euclid(360.0);
        let pitch = r.uniform(p.pitch_deg.0, p.pitch_deg.1).clamp(PITCH_RANGE_DEG.0, PITCH_RANGE_DEG.1);
        let rel = r.uniform(p.rel_height_m.0, p.rel_height_m.1);
        let tx = r.uniform(0.0, scene.width as f64);
        let ty = r.uniform(0.0, scene.height as f64);
        let Some(pose) = pose_at_target(scene, tx, ty, rel, yaw, pitch) else { continue };
        let cam = Camera { intrinsics: *k, pose: pose.0 };
        last = Some((pose.0.centre, yaw, pitch, rel, pose.1));
        let ok = cam.footprint_on_dsm(&height, &params).is_some_and(|c| c.iter().all(|q| scene.other_at_utm(q.x, q.y).is_some()));
        if ok {
            return (pose.0.centre, yaw, pitch, rel, pose.1);
        }
    }
    last.unwrap_or_else(|| {
        let (e, n) = scene.transform.pixel_to_utm(scene.width as f64 / 2.0, scene.height as f64 / 2.0);
        let h = scene.dsm.height_at_utm(e, n).unwrap_or(0.0);
        (Vector3::new(e, n, h + p.rel_height_m.1), 0.0, -90.0, p.rel_height_m.1, Vector3::new(e, n, h))
    })
}

/// The pose whose optical axis meets the DSM at map pixel (tx, ty), `rel` metres below the
/// camera: camera centre = target − (rel / sin(−pitch)) · optical axis.
pub fn pose_at_target(scene: &Scene, tx: f64, ty: f64, rel: f64, yaw: f64, pitch: f64) -> Option<(Pose, Vector3<f64>)> {
    let (e, n) = scene.transform.pixel_to_utm(tx, ty);
    let h = scene.dsm.height_at_utm(e, n)?;
    let target = Vector3::new(e, n, h);
    let probe = Pose::from_attitude(Vector3::zeros(), yaw, pitch, 0.0);
    let axis = probe.rotation.row(2).transpose();
    let range = rel / (-pitch).to_radians().sin();
    let centre = target - axis * range;
    Some((Pose::from_attitude(centre, yaw, pitch, 0.0), target))
}

/// Writes the dataset under `root`: region YAML, ref.tif + dsm.tif (GeoTIFFs with georeference
/// tags), the query frames, `Data/metadata/SPLIT_Thermal.json`, the per-scene CSV
/// `Data/Thermal-UAV/SPLIT/REGION/PLACE/metadata.csv`, and the ground truth
/// `GroundTruth/SPLIT_REGION.json`.
pub fn simulate(scene: &Scene, p: &SimParams, root: &Path) -> GeoResult<SimOutput> {
    p.validate()?;
    let k = Intrinsics::from_sensor(p.cam_size_mm, p.focal_len_mm, p.width, p.height);
    let layout = Layout::create(root, p)?;
    // Rasters.
    write_geotiff(
        &layout.ref_path,
        scene.width as u32,
        scene.height as u32,
        RasterData::Rgb8(&scene.map_rgb),
        &scene.transform,
        scene.zone,
        None,
        ROWS_PER_STRIP,
    )?;
    write_geotiff(
        &layout.dsm_path,
        scene.dsm.width as u32,
        scene.dsm.height as u32,
        RasterData::F32(&scene.dsm.data),
        &scene.dsm.transform,
        scene.zone,
        Some(f64::NAN),
        ROWS_PER_STRIP,
    )?;
    let region_yaml = layout.write_region_yaml(p, scene.zone, &scene.transform, &scene.dsm.transform)?;

    // Queries.
    let mut rng = Rng::new(p.seed);
    let n = p.poses.as_ref().map_or(p.queries, |v| v.len());
    let mut records = Vec::with_capacity(n);
    for i in 0..n {
        let (centre, yaw, pitch, rel, target) = match &p.poses {
            Some(v) => {
                let g = v[i];
                let (pose, target) = pose_at_target(scene, g.target_x, g.target_y, g.rel_height, g.yaw, g.pitch).ok_or_else(|| GeoError::OutsideMap {
                    what: format!("given pose {i} target (DSM no-data)"),
                    x: g.target_x,
                    y: g.target_y,
                    width: scene.width as u32,
                    height: scene.height as u32,
                })?;
                (pose.centre, g.yaw, g.pitch, g.rel_height, target)
            }
            None => random_pose(scene, &k, p, &mut rng),
        };
        let cam = Camera { intrinsics: k, pose: Pose::from_attitude(centre, yaw, pitch, 0.0) };
        let frame = scene.render(&cam);
        let truth = TruePose { centre, yaw, pitch, rel, target };
        records.push(layout.write_query(p, i, scene.zone, &truth, &frame, &mut rng)?);
    }
    layout.finish(p, region_yaml, records)
}

/// The true pose of a rendered query: camera centre (UTM E, N, height; metres), attitude
/// (degrees), height above the view centre (metres) and the view centre.
#[derive(Clone, Copy, Debug)]
pub(crate) struct TruePose {
    pub(crate) centre: Vector3<f64>,
    pub(crate) yaw: f64,
    pub(crate) pitch: f64,
    pub(crate) rel: f64,
    pub(crate) target: Vector3<f64>,
}

/// The folders and files of a simulated dataset under its root (the authors' layout).
pub(crate) struct Layout {
    root: PathBuf,
    pub(crate) ref_path: PathBuf,
    pub(crate) dsm_path: PathBuf,
    frame_dir: PathBuf,
    meta_dir: PathBuf,
    truth_dir: PathBuf,
    regions: PathBuf,
}

impl Layout {
    /// Creates the folders of region `p.region` under `root`.
    pub(crate) fn create(root: &Path, p: &SimParams) -> GeoResult<Self> {
        let ref_dir = root.join("Data/Reference_map").join(&p.region);
        let frame_dir = root.join(QUERY_DIR).join(&p.split).join(&p.region).join(&p.place).join(QUERY_MODALITY);
        let meta_dir = root.join(METADATA_DIR);
        let truth_dir = root.join(TRUTH_DIR);
        let regions = root.join(REGIONS_DIR);
        for d in [&ref_dir, &frame_dir, &meta_dir, &truth_dir, &regions] {
            io(std::fs::create_dir_all(d), d)?;
        }
        Ok(Self { root: root.to_path_buf(), ref_path: ref_dir.join("ref.tif"), dsm_path: ref_dir.join("dsm.tif"), frame_dir, meta_dir, truth_dir, regions })
    }

    /// Writes the region YAML: the tie point is the map's top-left corner, at DSM pixel (its
    /// offset).
    pub(crate) fn write_region_yaml(&self, p: &SimParams, zone: UtmZone, t: &GeoTransform, d: &GeoTransform) -> GeoResult<PathBuf> {
        let dsm_coor = ((t.x0 - d.x0) / d.res, (d.y0 - t.y0) / d.res);
        let r = &p.region;
        let yaml = format!(
            "{r}_UTM_SYSTEM: {zone}\n{r}_UAV_PLACES:\n  - {place}\n{r}_HIGH_REF_PATH: ./Data/Reference_map/{r}/ref.tif\n{r}_HIGH_DSM_PATH: ./Data/Reference_map/{r}/dsm.tif\n{r}_HIGH_REF_initialX: {x0}\n{r}_HIGH_REF_initialY: {y0}\n{r}_HIGH_REF_resolution: {res}\n{r}_HIGH_DSM_resolution: {dres}\n{r}_HIGH_REF_COORDINATE:\n  - 0.0\n  - 0.0\n{r}_HIGH_DSM_COORDINATE:\n  - {dcx:?}\n  - {dcy:?}\n",
            place = p.place,
            x0 = t.x0,
            y0 = t.y0,
            res = t.res,
            dres = d.res,
            dcx = dsm_coor.0,
            dcy = dsm_coor.1,
        );
        let region_yaml = self.regions.join(format!("{r}.yaml"));
        write(&region_yaml, yaml.as_bytes())?;
        Ok(region_yaml)
    }

    /// Saves query `i`'s frame and draws its telemetry errors from `rng` (in this order: yaw,
    /// pitch, height), giving its metadata and ground-truth records.
    pub(crate) fn write_query(&self, p: &SimParams, i: usize, zone: UtmZone, t: &TruePose, frame: &[u8], rng: &mut Rng) -> GeoResult<(QueryMeta, TruthRecord)> {
        let TruePose { centre, yaw, pitch, rel, target } = *t;
        let ext = match p.format {
            FrameFormat::Jpg => "JPG",
            FrameFormat::Png => "png",
        };
        let file = format!("SIM_{:04}.{ext}", i + 1);
        let path = self.frame_dir.join(&file);
        save_grey(&path, frame, p.width, p.height, p.format)?;
        let name = format!("./{QUERY_DIR}/{}/{}/{}/{QUERY_MODALITY}/{file}", p.split, p.region, p.place);
        let (lat, lon) = utm_to_wgs84(centre.x, centre.y, zone);
        let ye = rng.uniform(-p.yaw_error_deg, p.yaw_error_deg);
        let pe = rng.uniform(-p.pitch_error_deg, p.pitch_error_deg);
        let mut he = rng.uniform(-p.height_error_m, p.height_error_m);
        if p.height_error_percent > 0.0 {
            // Its own stream per query, so the poses and the other errors stay those of the same
            // seed without it (exact and noisy datasets then share their poses).
            let mut hr = Rng::new(p.seed ^ HEIGHT_PERCENT_STREAM ^ (i as u64).wrapping_mul(0x100_0000_01B3));
            he += rel * hr.uniform(-p.height_error_percent, p.height_error_percent) / 100.0;
        }
        // Metadata pitch stays a valid telemetry value: in [−90, −0.5].
        let meta_pitch = (pitch + pe).clamp(-90.0, -0.5);
        let meta = QueryMeta {
            name: name.clone(),
            lat,
            lon,
            abs_height: centre.z + he,
            rel_height: (rel + he).max(1.0),
            pitch: meta_pitch,
            yaw: (yaw + ye).rem_euclid(360.0),
            roll: 0.0,
            cam_size: p.cam_size_mm,
            focal_len: p.focal_len_mm,
            width: p.width,
            height: p.height,
            camera: None,
            sigmas: Default::default(),
        };
        let truth = TruthRecord {
            name,
            lat,
            lon,
            easting: centre.x,
            northing: centre.y,
            abs_height: centre.z,
            rel_height: rel,
            yaw,
            pitch,
            roll: 0.0,
            view_centre_e: target.x,
            view_centre_n: target.y,
            view_centre_h: target.z,
            yaw_error: ye,
            pitch_error: meta_pitch - pitch,
            height_error: he,
        };
        Ok((meta, truth))
    }

    /// Writes the metadata JSON, the per-scene CSV and the ground truth.
    pub(crate) fn finish(&self, p: &SimParams, region_yaml: PathBuf, records: Vec<(QueryMeta, TruthRecord)>) -> GeoResult<SimOutput> {
        let (metas, truths): (Vec<QueryMeta>, Vec<TruthRecord>) = records.into_iter().unzip();
        let metadata_json = self.meta_dir.join(format!("{}_{QUERY_MODALITY}.json", p.split));
        let js = serde_json::to_string_pretty(&metas).map_err(|e| GeoError::Parse { path: metadata_json.clone(), message: e.to_string() })?;
        write(&metadata_json, js.as_bytes())?;
        let metadata_csv = self.frame_dir.parent().unwrap_or(&self.frame_dir).join("metadata.csv");
        write_metadata_csv(&metadata_csv, &metas)?;
        let truth_json = self.truth_dir.join(format!("{}_{}.json", p.split, p.region));
        let js = serde_json::to_string_pretty(&truths).map_err(|e| GeoError::Parse { path: truth_json.clone(), message: e.to_string() })?;
        write(&truth_json, js.as_bytes())?;
        Ok(SimOutput { root: self.root.clone(), region_yaml, metadata_json, metadata_csv, truth_json, metadata: metas, truth: truths })
    }
}

fn save_grey(path: &Path, px: &[u8], w: u32, h: u32, f: FrameFormat) -> GeoResult<()> {
    let img = image::GrayImage::from_raw(w, h, px.to_vec()).ok_or_else(|| GeoError::bad(path.display(), "frame", format!("{} pixels", w * h), px.len()))?;
    let err = |e: image::ImageError| GeoError::Parse { path: path.into(), message: e.to_string() };
    match f {
        FrameFormat::Png => img.save_with_format(path, image::ImageFormat::Png).map_err(err),
        FrameFormat::Jpg => {
            let file = std::fs::File::create(path).map_err(|e| GeoError::io(path, e))?;
            let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(std::io::BufWriter::new(file), JPEG_QUALITY);
            enc.encode_image(&img).map_err(err)
        }
    }
}

/// Reads a ground-truth file written by [`simulate`].
pub fn load_truth(path: &Path) -> GeoResult<Vec<TruthRecord>> {
    let text = std::fs::read_to_string(path).map_err(|e| GeoError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| GeoError::Parse { path: path.into(), message: e.to_string() })
}

/// Reads a user DSM GeoTIFF for a scene: its own georeference if it has one, else assumed to
/// span the map (`map`, `map_size`) exactly.
pub fn load_dsm_for_scene(path: &Path, map: &GeoTransform, map_size: (usize, usize)) -> GeoResult<Dsm> {
    let mut f = RasterFile::open(path)?;
    let info = f.info().clone();
    let t = info.transform.unwrap_or(GeoTransform { x0: map.x0, y0: map.y0, res: map.res * map_size.0 as f64 / info.width as f64 });
    Dsm::read(&mut f, t, 0, 0, info.width as usize, info.height as usize)
}

#[cfg(test)]
mod map_resolution_tests {
    use super::*;

    fn tiny() -> Scene {
        let (w, h) = (40, 30);
        let transform = GeoTransform { x0: SIM_ORIGIN_E, y0: SIM_ORIGIN_N, res: SIM_MAP_RES_M };
        let dsm = synthetic_dsm(&transform, w, h, &TerrainParams::default());
        Scene { width: w, height: h, map_rgb: vec![0; w * h * 3], other: vec![0.0; w * h], covered: vec![true; w * h], transform, zone: SIM_ZONE, dsm }
    }

    #[test]
    fn a_coarser_map_resolution_widens_the_map_and_its_dsm() {
        let s = tiny().at_map_resolution(2.0, &DsmSource::Synthetic(TerrainParams::default())).unwrap();
        assert_eq!((s.width, s.height, s.transform.res, s.transform.x0, s.transform.y0), (40, 30, 2.0, SIM_ORIGIN_E, SIM_ORIGIN_N));
        // The DSM keeps its cell size and spans the 80 m × 60 m map.
        assert_eq!(s.dsm.transform.res, TerrainParams::default().res_m);
        assert!(s.dsm.width as f64 * s.dsm.transform.res >= 80.0 && s.dsm.height as f64 * s.dsm.transform.res >= 60.0);
        for bad in [0.0, -1.0, f64::NAN, 1e6] {
            let e = tiny().at_map_resolution(bad, &DsmSource::Synthetic(TerrainParams::default())).unwrap_err().to_string();
            assert!(e.contains("map_res_m"), "{bad}: {e}");
        }
    }
}
