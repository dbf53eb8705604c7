//! The region file `ROOT/Regions_params/REGION.yaml` of the authors' layout (docs/architecture.md
//! §6), with keys prefixed `REGION_` (and the reference type, `HIGH` by default):
//! `REGION_UTM_SYSTEM`, `REGION_HIGH_REF_PATH`, `REGION_HIGH_DSM_PATH`,
//! `REGION_HIGH_REF_initialX`, `REGION_HIGH_REF_initialY`, `REGION_HIGH_REF_resolution`,
//! `REGION_HIGH_DSM_resolution`, `REGION_HIGH_REF_COORDINATE`, `REGION_HIGH_DSM_COORDINATE`,
//! optionally `REGION_UAV_PLACES`. Where the file lacks the georeference, the GeoTIFFs' own tags
//! are used.
//!
//! The tie coordinates follow the authors' code: ortho pixel `x` corresponds to DSM pixel
//! `dsm_coor + (x − ref_coor)·ref_res/dsm_res`, i.e. the two `COORDINATE`s are the same ground
//! point in each raster (equal values and resolutions mean aligned rasters).

use std::path::{Path, PathBuf};

use serde_yaml::Value;

use super::error::{GeoError, GeoResult};
use super::raster::{read_ortho_window, Dsm, GeoTransform, OrthoWindow, RasterFile};
use super::utm::UtmZone;

/// Folder of the region files under the dataset root.
pub const REGIONS_DIR: &str = "Regions_params";
/// The authors' only reference type in the published dataset (`opt.Ref_type`).
pub const DEFAULT_REF_TYPE: &str = "HIGH";

/// A region: its UTM zone, the ortho and DSM files and their georeference.
#[derive(Clone, Debug)]
pub struct Region {
    /// Region name (the YAML file stem and key prefix).
    pub name: String,
    /// Dataset root; `./Data/...` paths are relative to it.
    pub root: PathBuf,
    /// UTM zone of both rasters.
    pub zone: UtmZone,
    /// Ortho-photo file.
    pub ref_path: PathBuf,
    /// DSM file.
    pub dsm_path: PathBuf,
    /// Ortho georeference (map pixels ↔ UTM).
    pub ref_transform: GeoTransform,
    /// DSM georeference.
    pub dsm_transform: GeoTransform,
    /// Ortho size, pixels (width, height).
    pub ref_size: (u32, u32),
    /// DSM size, pixels (width, height).
    pub dsm_size: (u32, u32),
    /// `REGION_UAV_PLACES`, if listed.
    pub places: Vec<String>,
}

/// Resolves a path from a dataset file: `./Data/x` and other relative paths against `root`,
/// Raster resolutions accepted, metres per pixel: from 1 cm (finer than any ortho-photo or DSM
/// product) to 1 km; outside it a resolution is a unit error (degrees, millimetres).
pub const RESOLUTION_RANGE_M: std::ops::RangeInclusive<f64> = 0.01..=1000.0;

/// absolute paths unchanged.
pub fn resolve_path(root: &Path, p: &str) -> PathBuf {
    let q = Path::new(p.trim());
    if q.is_absolute() {
        q.to_path_buf()
    } else {
        let s = p.trim().trim_start_matches("./");
        root.join(s)
    }
}

struct Keys<'a> {
    map: &'a serde_yaml::Mapping,
    path: &'a Path,
    prefix: String,
}

impl Keys<'_> {
    fn get(&self, key: &str) -> Option<&Value> {
        self.map.get(Value::String(format!("{}{}", self.prefix, key)))
    }
    fn full(&self, key: &str) -> String {
        format!("{}{}", self.prefix, key)
    }
    fn f64(&self, key: &str) -> GeoResult<Option<f64>> {
        match self.get(key) {
            None | Some(Value::Null) => Ok(None),
            Some(v) => num(v).map(Some).ok_or_else(|| GeoError::bad(self.path.display(), self.full(key), "a number", format!("{v:?}"))),
        }
    }
    fn string(&self, key: &str) -> GeoResult<Option<String>> {
        match self.get(key) {
            None | Some(Value::Null) => Ok(None),
            Some(Value::String(s)) => Ok(Some(s.clone())),
            Some(Value::Number(n)) => Ok(Some(n.to_string())),
            Some(v) => Err(GeoError::bad(self.path.display(), self.full(key), "a string", format!("{v:?}"))),
        }
    }
    fn pair(&self, key: &str) -> GeoResult<Option<(f64, f64)>> {
        match self.get(key) {
            None | Some(Value::Null) => Ok(None),
            Some(Value::Sequence(s)) if s.len() == 2 => match (num(&s[0]), num(&s[1])) {
                (Some(a), Some(b)) => Ok(Some((a, b))),
                _ => Err(GeoError::bad(self.path.display(), self.full(key), "two numbers [x, y]", format!("{s:?}"))),
            },
            Some(v) => Err(GeoError::bad(self.path.display(), self.full(key), "two numbers [x, y]", format!("{v:?}"))),
        }
    }
    fn require_string(&self, key: &str) -> GeoResult<String> {
        self.string(key)?.ok_or_else(|| GeoError::MissingKey { path: self.path.into(), key: self.full(key), hint: String::new() })
    }
}

fn num(v: &Value) -> Option<f64> {
    match v {
        Value::Number(n) => n.as_f64(),
        Value::String(s) => s.trim().parse().ok(),
        _ => None,
    }
}

impl Region {
    /// Loads `root/Regions_params/NAME.yaml` with reference type `HIGH`.
    pub fn load(root: &Path, name: &str) -> GeoResult<Self> {
        Self::load_with(root, name, DEFAULT_REF_TYPE)
    }

    /// Loads a region with another reference type (the `HIGH` of `REGION_HIGH_REF_PATH`).
    pub fn load_with(root: &Path, name: &str, ref_type: &str) -> GeoResult<Self> {
        let path = root.join(REGIONS_DIR).join(format!("{name}.yaml"));
        let text = std::fs::read_to_string(&path).map_err(|e| GeoError::io(&path, e))?;
        let doc: Value = serde_yaml::from_str(&text).map_err(|e| GeoError::Parse { path: path.clone(), message: e.to_string() })?;
        let Value::Mapping(map) = &doc else {
            return Err(GeoError::Parse { path: path.clone(), message: "top level is not a mapping of keys".into() });
        };
        let k = Keys { map, path: &path, prefix: format!("{name}_") };
        let rt = |s: &str| format!("{ref_type}_{s}");

        let ref_path = resolve_path(root, &k.require_string(&rt("REF_PATH"))?);
        let dsm_path = resolve_path(root, &k.require_string(&rt("DSM_PATH"))?);
        let ref_file = RasterFile::open(&ref_path)?;
        let dsm_file = RasterFile::open(&dsm_path)?;
        let ri = ref_file.info().clone();
        let di = dsm_file.info().clone();

        let zone = match k.string("UTM_SYSTEM")? {
            Some(s) => UtmZone::parse(&s).map_err(|_| GeoError::bad(path.display(), k.full("UTM_SYSTEM"), "a UTM zone like 49N", format!("{s:?}")))?,
            None => ri.zone.or(di.zone).ok_or_else(|| GeoError::MissingKey {
                path: path.clone(),
                key: k.full("UTM_SYSTEM"),
                hint: " (and neither GeoTIFF has a WGS84/UTM ProjectedCSTypeGeoKey)".into(),
            })?,
        };

        // Both rasters must be in metres on the zone's UTM grid: degrees read as metres would
        // size every window absurdly.
        for info in [&ri, &di] {
            if let Some(code) = info.geographic_epsg {
                return Err(GeoError::Unsupported {
                    path: info.path.clone(),
                    message: format!("the GeoTIFF is in geographic coordinates (EPSG:{code}, degrees); the region needs metres on a UTM grid: reproject it, e.g. `gdalwarp -t_srs EPSG:{} {} out.tif`", zone.epsg(), info.path.display()),
                });
            }
            if let Some(z) = info.zone {
                if z != zone {
                    return Err(GeoError::bad(
                        path.display(),
                        k.full("UTM_SYSTEM"),
                        format!("the zone of {} (EPSG:{})", info.path.display(), z.epsg()),
                        format!("EPSG:{}", zone.epsg()),
                    ));
                }
            }
        }
        let (ix, iy, rres) = (k.f64(&rt("REF_initialX"))?, k.f64(&rt("REF_initialY"))?, k.f64(&rt("REF_resolution"))?);
        let ref_transform = match (ix, iy, rres) {
            (Some(x0), Some(y0), Some(res)) => {
                if !RESOLUTION_RANGE_M.contains(&res) {
                    return Err(GeoError::bad(
                        path.display(),
                        k.full(&rt("REF_resolution")),
                        format!("a resolution in [{}, {}] m", RESOLUTION_RANGE_M.start(), RESOLUTION_RANGE_M.end()),
                        res,
                    ));
                }
                for (key, v) in [("REF_initialX", x0), ("REF_initialY", y0)] {
                    if !v.is_finite() {
                        return Err(GeoError::bad(path.display(), k.full(&rt(key)), "a finite map coordinate in metres", v));
                    }
                }
                GeoTransform { x0, y0, res }
            }
            _ => ri.transform.ok_or_else(|| GeoError::NoGeoreference {
                path: ref_path.clone(),
                message: format!(
                    "{} lacks {} / {} / {} and the GeoTIFF has no ModelTiepoint + ModelPixelScale",
                    path.display(),
                    k.full(&rt("REF_initialX")),
                    k.full(&rt("REF_initialY")),
                    k.full(&rt("REF_resolution"))
                ),
            })?,
        };

        let (dres, rc, dc) = (k.f64(&rt("DSM_resolution"))?, k.pair(&rt("REF_COORDINATE"))?, k.pair(&rt("DSM_COORDINATE"))?);
        let dsm_transform = match (dres, rc, dc) {
            (Some(dres), Some(rc), Some(dc)) => {
                if !RESOLUTION_RANGE_M.contains(&dres) {
                    return Err(GeoError::bad(
                        path.display(),
                        k.full(&rt("DSM_resolution")),
                        format!("a resolution in [{}, {}] m", RESOLUTION_RANGE_M.start(), RESOLUTION_RANGE_M.end()),
                        dres,
                    ));
                }
                for (key, (a, b)) in [("REF_COORDINATE", rc), ("DSM_COORDINATE", dc)] {
                    if !(a.is_finite() && b.is_finite()) {
                        return Err(GeoError::bad(path.display(), k.full(&rt(key)), "a finite pixel pair", format!("[{a}, {b}]")));
                    }
                }
                let r = ref_transform;
                GeoTransform { x0: r.x0 + rc.0 * r.res - dc.0 * dres, y0: r.y0 - rc.1 * r.res + dc.1 * dres, res: dres }
            }
            _ => di.transform.ok_or_else(|| GeoError::NoGeoreference {
                path: dsm_path.clone(),
                message: format!(
                    "{} lacks {} / {} / {} and the GeoTIFF has no ModelTiepoint + ModelPixelScale",
                    path.display(),
                    k.full(&rt("DSM_resolution")),
                    k.full(&rt("REF_COORDINATE")),
                    k.full(&rt("DSM_COORDINATE"))
                ),
            })?,
        };

        // A DSM beside the map (a wrong tie point or resolution) would only surface per query,
        // as matches without heights.
        let extent = |t: &GeoTransform, (w, h): (u32, u32)| (t.x0, t.x0 + w as f64 * t.res, t.y0 - h as f64 * t.res, t.y0);
        let (m, d) = (extent(&ref_transform, (ri.width, ri.height)), extent(&dsm_transform, (di.width, di.height)));
        if !(d.0 < m.1 && m.0 < d.1 && d.2 < m.3 && m.2 < d.3) {
            return Err(GeoError::NoHeight {
                dsm: dsm_path.clone(),
                what: format!("the map {}", ref_path.display()),
                reason: format!(
                    "the DSM (E {:.1}..{:.1}, N {:.1}..{:.1}) does not overlap the map (E {:.1}..{:.1}, N {:.1}..{:.1}); check the georeference in {}",
                    d.0,
                    d.1,
                    d.2,
                    d.3,
                    m.0,
                    m.1,
                    m.2,
                    m.3,
                    path.display()
                ),
            });
        }
        let places = match k.get("UAV_PLACES") {
            Some(Value::Sequence(s)) => s
                .iter()
                .filter_map(|v| match v {
                    Value::String(s) => Some(s.clone()),
                    Value::Number(n) => Some(n.to_string()),
                    _ => None,
                })
                .collect(),
            _ => Vec::new(),
        };

        Ok(Self {
            name: name.to_string(),
            root: root.to_path_buf(),
            zone,
            ref_path,
            dsm_path,
            ref_transform,
            dsm_transform,
            ref_size: (ri.width, ri.height),
            dsm_size: (di.width, di.height),
            places,
        })
    }

    /// UTM (E, N) of the continuous map (ortho) pixel position.
    pub fn map_pixel_to_utm(&self, x: f64, y: f64) -> (f64, f64) {
        self.ref_transform.pixel_to_utm(x, y)
    }

    /// Continuous map pixel position of UTM (E, N).
    pub fn utm_to_map_pixel(&self, e: f64, n: f64) -> (f64, f64) {
        self.ref_transform.utm_to_pixel(e, n)
    }

    /// Whether the continuous map pixel position lies on the map.
    pub fn contains_map_pixel(&self, x: f64, y: f64) -> bool {
        x >= 0.0 && y >= 0.0 && x < self.ref_size.0 as f64 && y < self.ref_size.1 as f64
    }

    /// Opens the ortho file (header only).
    pub fn open_ortho(&self) -> GeoResult<RasterFile> {
        RasterFile::open(&self.ref_path)
    }

    /// Opens the DSM file (header only).
    pub fn open_dsm(&self) -> GeoResult<RasterFile> {
        RasterFile::open(&self.dsm_path)
    }

    /// Reads the ortho window (col, row, width, height) in map pixels.
    pub fn read_ortho(&self, col: i64, row: i64, width: usize, height: usize) -> GeoResult<OrthoWindow> {
        read_ortho_window(&mut self.open_ortho()?, col, row, width, height)
    }

    /// Reads the DSM under the map window (col, row, width, height), plus `margin_m` metres on
    /// every side (so rays and bilinear lookups near the edge still find data).
    pub fn read_dsm_for_map_window(&self, col: i64, row: i64, width: usize, height: usize, margin_m: f64) -> GeoResult<Dsm> {
        let (e0, n0) = self.map_pixel_to_utm(col as f64, row as f64);
        let (e1, n1) = self.map_pixel_to_utm((col + width as i64) as f64, (row + height as i64) as f64);
        let d = self.dsm_transform;
        let (x0, y0) = d.utm_to_pixel(e0 - margin_m, n0 + margin_m);
        let (x1, y1) = d.utm_to_pixel(e1 + margin_m, n1 - margin_m);
        let (c0, r0) = (x0.floor() as i64, y0.floor() as i64);
        let (c1, r1) = (x1.ceil() as i64, y1.ceil() as i64);
        Dsm::read(&mut self.open_dsm()?, d, c0, r0, (c1 - c0).max(1) as usize, (r1 - r0).max(1) as usize)
    }

    /// Reads the whole DSM (small maps, the simulator).
    pub fn read_dsm(&self) -> GeoResult<Dsm> {
        Dsm::read(&mut self.open_dsm()?, self.dsm_transform, 0, 0, self.dsm_size.0 as usize, self.dsm_size.1 as usize)
    }
}
