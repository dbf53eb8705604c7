//! The region file `ROOT/Regions_params/REGION.yaml` of the authors' layout (docs/architecture.md
//! §6), with keys prefixed `REGION_` (and the reference type, `HIGH` by default):
//! `REGION_UTM_SYSTEM`, `REGION_HIGH_REF_PATH`, `REGION_HIGH_DSM_PATH`,
//! `REGION_HIGH_REF_initialX`, `REGION_HIGH_REF_initialY`, `REGION_HIGH_REF_resolution`,
//! `REGION_HIGH_DSM_resolution`, `REGION_HIGH_REF_COORDINATE`, `REGION_HIGH_DSM_COORDINATE`,
//! optionally `REGION_UAV_PLACES`. Where the file lacks the georeference, the GeoTIFFs' own tags
//! are used.
//!
//! The map's CRS is `REGION_CRS` (`EPSG:25832`), else `REGION_UTM_SYSTEM`, else the GeoTIFFs'
//! ProjectedCSTypeGeoKey (keys the files carry must agree with the region file's); see [`super::crs`] for the metric frame
//! every other coordinate of a region is in. The georeference keys are in the CRS's grid units.
//! [`Region::from_rasters`] builds a region from rasters already in memory, without files.
//!
//! The tie coordinates follow the authors' code: ortho pixel `x` corresponds to DSM pixel
//! `dsm_coor + (x − ref_coor)·ref_res/dsm_res`, i.e. the two `COORDINATE`s are the same ground
//! point in each raster (equal values and resolutions mean aligned rasters).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde_yaml::Value;

use super::crs::{MapCrs, MapPoint};
use super::error::{GeoError, GeoResult};
use super::raster::{fixed_name, read_ortho_window, Dsm, GeoTransform, OrthoWindow, RasterFile, RasterInfo};
use super::utm::UtmZone;

/// Folder of the region files under the dataset root.
pub const REGIONS_DIR: &str = "Regions_params";
/// The authors' only reference type in the published dataset (`opt.Ref_type`).
pub const DEFAULT_REF_TYPE: &str = "HIGH";

/// A region: its CRS, the ortho and DSM (files, or rasters in memory) and their georeference in
/// the metric frame.
#[derive(Clone, Debug)]
pub struct Region {
    /// Region name (the YAML file stem and key prefix).
    pub name: String,
    /// Dataset root; `./Data/...` paths are relative to it (empty for an in-memory region).
    pub root: PathBuf,
    /// The CRS of both rasters and the metric frame (E, N) of every coordinate here.
    pub crs: MapCrs,
    /// Ortho-photo file (for an in-memory region, a label `memory:NAME/ortho` naming it in
    /// messages).
    pub ref_path: PathBuf,
    /// DSM file (for an in-memory region, a label `memory:NAME/dsm`).
    pub dsm_path: PathBuf,
    /// Ortho georeference (map pixels ↔ metric frame E, N).
    pub ref_transform: GeoTransform,
    /// DSM georeference (metric frame).
    pub dsm_transform: GeoTransform,
    /// Ortho size, pixels (width, height).
    pub ref_size: (u32, u32),
    /// DSM size, pixels (width, height).
    pub dsm_size: (u32, u32),
    /// `REGION_UAV_PLACES`, if listed.
    pub places: Vec<String>,
    /// The rasters of an in-memory region ([`Region::from_rasters`]); `None`: read from the files.
    memory: Option<Arc<MemoryRasters>>,
}

/// The whole ortho and DSM of an in-memory region.
struct MemoryRasters {
    ortho: OrthoWindow,
    dsm: Dsm,
}

impl std::fmt::Debug for MemoryRasters {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ortho {}×{}×{}, DSM {}×{}", self.ortho.width, self.ortho.height, self.ortho.channels, self.dsm.width, self.dsm.height)
    }
}

/// The EPSG code a GeoTIFF declares: its projected CRS, or its geographic one (refused later
/// with the fix).
fn declared_epsg(info: &RasterInfo) -> Option<u32> {
    info.projected_epsg.or(info.geographic_epsg)
}

/// A geographic (degrees) raster's refusal, with the `gdalwarp` command that reprojects it to
/// the UTM zone of its centre at about its own resolution.
fn geographic_error(info: &RasterInfo, code: u32) -> GeoError {
    let (zone, res) = match info.transform {
        Some(t) => {
            let (lon, lat) = t.pixel_to_utm(info.width as f64 / 2.0, info.height as f64 / 2.0);
            // A degree of latitude is ~111 km: the pixel's ground size, rounded to 1 mm.
            let res_m = (t.res * super::utm::AUTHORS_METRES_PER_DEGREE * 1000.0).round() / 1000.0;
            (UtmZone::for_position(lat, lon).epsg().to_string(), res_m.to_string())
        }
        None => ("326zz".into(), "RES".into()),
    };
    GeoError::Unsupported {
        path: info.path.clone(),
        message: format!(
            "the GeoTIFF is in geographic coordinates (EPSG:{code}, degrees); the region needs a projected grid in metres: reproject it to the UTM zone of its centre, e.g. `gdalwarp -t_srs EPSG:{zone} -tr {res} {res} -r bilinear {} {}`",
            info.path.display(),
            fixed_name(&info.path, "utm")
        ),
    }
}

/// The `gdalwarp` command that reprojects `path` into EPSG `code` at `res` (grid units).
fn gdalwarp_to(path: &Path, code: u32, res: f64) -> String {
    format!("gdalwarp -t_srs EPSG:{code} -tr {res} {res} -r bilinear {} {}", path.display(), fixed_name(path, &format!("epsg{code}")))
}

/// Checks the DSM overlaps the map (both in the metric frame): a DSM beside the map (a wrong
/// tie point or resolution) would only surface per query, as matches without heights.
fn check_overlap(map: (&GeoTransform, (u32, u32)), dsm: (&GeoTransform, (u32, u32)), dsm_label: &Path, map_label: &Path, hint: &str) -> GeoResult<()> {
    let extent = |t: &GeoTransform, (w, h): (u32, u32)| (t.x0, t.x0 + w as f64 * t.res, t.y0 - h as f64 * t.res, t.y0);
    let (m, d) = (extent(map.0, map.1), extent(dsm.0, dsm.1));
    if !(d.0 < m.1 && m.0 < d.1 && d.2 < m.3 && m.2 < d.3) {
        return Err(GeoError::NoHeight {
            dsm: dsm_label.to_path_buf(),
            what: format!("the map {}", map_label.display()),
            reason: format!(
                "the DSM (E {:.1}..{:.1}, N {:.1}..{:.1}) does not overlap the map (E {:.1}..{:.1}, N {:.1}..{:.1}); check the georeference{hint}",
                d.0, d.1, d.2, d.3, m.0, m.1, m.2, m.3
            ),
        });
    }
    Ok(())
}

/// Raster resolutions accepted, metres per pixel: from 1 cm (finer than any ortho-photo or DSM
/// product) to 1 km; outside it a resolution is a unit error (degrees, millimetres).
pub const RESOLUTION_RANGE_M: std::ops::RangeInclusive<f64> = 0.01..=1000.0;

/// Resolves a path from a dataset file: `./Data/x` and other relative paths against `root`,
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

        // The CRS: REGION_CRS, else REGION_UTM_SYSTEM, else the GeoTIFFs' keys.
        let zone_key = match k.string("UTM_SYSTEM")? {
            Some(s) => Some(UtmZone::parse(&s).map_err(|_| GeoError::bad(path.display(), k.full("UTM_SYSTEM"), "a UTM zone like 49N", format!("{s:?}")))?),
            None => None,
        };
        let crs_key = match k.string("CRS")? {
            Some(s) => {
                let t = s.trim();
                let digits = t.strip_prefix("EPSG:").or_else(|| t.strip_prefix("epsg:")).unwrap_or(t);
                Some(digits.trim().parse::<u32>().map_err(|_| GeoError::bad(path.display(), k.full("CRS"), "an EPSG code like EPSG:25832", format!("{s:?}")))?)
            }
            None => None,
        };
        let (code, code_key) = match (crs_key, zone_key) {
            (Some(c), _) => (c, Some(k.full("CRS"))),
            (None, Some(z)) => (z.epsg(), Some(k.full("UTM_SYSTEM"))),
            (None, None) => (
                declared_epsg(&ri).or(declared_epsg(&di)).ok_or_else(|| GeoError::MissingKey {
                    path: path.clone(),
                    key: k.full("UTM_SYSTEM"),
                    hint: format!(" (or {}; and neither GeoTIFF declares its CRS in ProjectedCSTypeGeoKey)", k.full("CRS")),
                })?,
                None,
            ),
        };

        // Both rasters must be on the region's projected grid in metres: degrees read as metres
        // would size every window absurdly, and two grids would need resampling.
        for info in [&ri, &di] {
            if let Some(g) = info.geographic_epsg {
                return Err(geographic_error(info, g));
            }
        }
        if let Some(key) = &code_key {
            for info in [&ri, &di] {
                if let Some(c) = info.projected_epsg.filter(|&c| c != code) {
                    return Err(GeoError::bad(path.display(), key.clone(), format!("the CRS of {} (EPSG:{c})", info.path.display()), format!("EPSG:{code}")));
                }
            }
        }
        if let (Some(rc), Some(dc)) = (ri.projected_epsg, di.projected_epsg) {
            if rc != dc {
                let dres = di.transform.map(|t| t.res).unwrap_or(1.0);
                return Err(GeoError::Unsupported {
                    path: dsm_path.clone(),
                    message: format!(
                        "the DSM is in EPSG:{dc} but the map {} is in EPSG:{rc}; both must share the map's grid: reproject the DSM with `{}`",
                        ref_path.display(),
                        gdalwarp_to(&dsm_path, rc, dres)
                    ),
                });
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

        let centre = ref_transform.pixel_to_utm(ri.width as f64 / 2.0, ri.height as f64 / 2.0);
        let crs = MapCrs::from_epsg(code, centre).map_err(|e| match e {
            GeoError::Crs { epsg, message } => GeoError::Crs {
                epsg,
                message: format!(
                    "{message} (region {}); reproject both rasters to the map's UTM zone 326zz (north) / 327zz (south), e.g. `gdalwarp -t_srs EPSG:326zz -tr R R -r bilinear {} out.tif` with R the pixel size in metres",
                    path.display(),
                    ref_path.display()
                ),
            },
            other => other,
        })?;
        let (ref_transform, dsm_transform) = (crs.transform_to_metric(&ref_transform), crs.transform_to_metric(&dsm_transform));
        check_overlap(
            (&ref_transform, (ri.width, ri.height)),
            (&dsm_transform, (di.width, di.height)),
            &dsm_path,
            &ref_path,
            &format!(" in {}", path.display()),
        )?;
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
            crs,
            ref_path,
            dsm_path,
            ref_transform,
            dsm_transform,
            ref_size: (ri.width, ri.height),
            dsm_size: (di.width, di.height),
            places,
            memory: None,
        })
    }

    /// A region from rasters already in memory, without files: the whole ortho-photo (e.g.
    /// [`OrthoWindow::from_u8`]) with its georeference `ortho_transform`, the DSM with its own
    /// (both north-up, square pixels, in the grid units of EPSG `epsg`), as a GeoTIFF's tags
    /// would give them. The rasters are read by window exactly as files are, so a
    /// [`crate::pipeline::Localizer`] localizes against it as against a loaded region.
    pub fn from_rasters(name: &str, ortho: OrthoWindow, ortho_transform: GeoTransform, dsm: Dsm, epsg: u32) -> GeoResult<Self> {
        let what = format!("in-memory region {name}");
        if ortho.col != 0 || ortho.row != 0 || ortho.width == 0 || ortho.height == 0 {
            return Err(GeoError::bad(
                &what,
                "ortho",
                "the whole map (col = row = 0, non-empty)",
                format!("{}×{} at ({}, {})", ortho.width, ortho.height, ortho.col, ortho.row),
            ));
        }
        let n = ortho.width * ortho.height;
        if !matches!(ortho.channels, 1 | 3) || ortho.data.len() != ortho.channels * n || ortho.valid.len() != n {
            return Err(GeoError::bad(
                &what,
                "ortho",
                format!("1 or 3 planes of {n} values and {n} validity values"),
                format!("{} planes, {} values, {} validity values", ortho.channels, ortho.data.len(), ortho.valid.len()),
            ));
        }
        if dsm.width == 0 || dsm.height == 0 || dsm.data.len() != dsm.width * dsm.height {
            return Err(GeoError::bad(&what, "dsm", format!("{} heights ({}×{})", dsm.width * dsm.height, dsm.width, dsm.height), dsm.data.len()));
        }
        let (w, h) = (u32::try_from(ortho.width), u32::try_from(ortho.height));
        let (dw, dh) = (u32::try_from(dsm.width), u32::try_from(dsm.height));
        let (Ok(w), Ok(h), Ok(dw), Ok(dh)) = (w, h, dw, dh) else {
            return Err(GeoError::bad(&what, "size", "at most 2^32 − 1 pixels a side", format!("{}×{}", ortho.width, ortho.height)));
        };
        for (field, t) in [("ortho_transform", &ortho_transform), ("dsm.transform", &dsm.transform)] {
            if !(t.x0.is_finite() && t.y0.is_finite() && t.res.is_finite() && t.res > 0.0) {
                return Err(GeoError::bad(&what, field, "a finite corner and a positive pixel size", format!("({}, {}) at {}", t.x0, t.y0, t.res)));
            }
        }
        let centre = ortho_transform.pixel_to_utm(w as f64 / 2.0, h as f64 / 2.0);
        let crs = MapCrs::from_epsg(epsg, centre)?;
        let ref_transform = crs.transform_to_metric(&ortho_transform);
        let dsm_transform = crs.transform_to_metric(&dsm.transform);
        for (field, t) in [("ortho_transform", &ref_transform), ("dsm.transform", &dsm_transform)] {
            if !RESOLUTION_RANGE_M.contains(&t.res) {
                return Err(GeoError::bad(&what, field, format!("a resolution in [{}, {}] m", RESOLUTION_RANGE_M.start(), RESOLUTION_RANGE_M.end()), t.res));
            }
        }
        let ref_path = PathBuf::from(format!("memory:{name}/ortho"));
        let dsm_path = PathBuf::from(format!("memory:{name}/dsm"));
        check_overlap((&ref_transform, (w, h)), (&dsm_transform, (dw, dh)), &dsm_path, &ref_path, "")?;
        let dsm = Dsm { transform: dsm_transform, ..dsm };
        Ok(Self {
            name: name.to_string(),
            root: PathBuf::new(),
            crs,
            ref_path,
            dsm_path,
            ref_transform,
            dsm_transform,
            ref_size: (w, h),
            dsm_size: (dw, dh),
            places: Vec::new(),
            memory: Some(Arc::new(MemoryRasters { ortho, dsm })),
        })
    }

    /// Whether the rasters are in memory ([`Region::from_rasters`]) rather than in files.
    pub fn is_in_memory(&self) -> bool {
        self.memory.is_some()
    }

    /// WGS84 (latitude, longitude), degrees, of the metric-frame point (E, N).
    pub fn to_wgs84(&self, e: f64, n: f64) -> GeoResult<(f64, f64)> {
        self.crs.metric_to_wgs84(e, n)
    }

    /// Metric-frame (E, N), metres, of the WGS84 position (latitude, longitude), degrees: e.g.
    /// a GPS position prior.
    pub fn from_wgs84(&self, lat: f64, lon: f64) -> GeoResult<(f64, f64)> {
        self.crs.wgs84_to_metric(lat, lon)
    }

    /// The metric-frame point (E, N) in the map's own CRS.
    pub fn to_map_crs(&self, e: f64, n: f64) -> MapPoint {
        self.crs.map_point(e, n)
    }

    /// Metric-frame (E, N) of the continuous map (ortho) pixel position (UTM for a UTM map).
    pub fn map_pixel_to_utm(&self, x: f64, y: f64) -> (f64, f64) {
        self.ref_transform.pixel_to_utm(x, y)
    }

    /// Continuous map pixel position of metric-frame (E, N).
    pub fn utm_to_map_pixel(&self, e: f64, n: f64) -> (f64, f64) {
        self.ref_transform.utm_to_pixel(e, n)
    }

    /// Whether the continuous map pixel position lies on the map.
    pub fn contains_map_pixel(&self, x: f64, y: f64) -> bool {
        x >= 0.0 && y >= 0.0 && x < self.ref_size.0 as f64 && y < self.ref_size.1 as f64
    }

    /// Opens the ortho file (header only); an error for an in-memory region.
    pub fn open_ortho(&self) -> GeoResult<RasterFile> {
        self.no_file(&self.ref_path)?;
        RasterFile::open(&self.ref_path)
    }

    /// Opens the DSM file (header only); an error for an in-memory region.
    pub fn open_dsm(&self) -> GeoResult<RasterFile> {
        self.no_file(&self.dsm_path)?;
        RasterFile::open(&self.dsm_path)
    }

    fn no_file(&self, label: &Path) -> GeoResult<()> {
        match self.memory {
            Some(_) => Err(GeoError::Unsupported { path: label.to_path_buf(), message: "an in-memory region has no file to open".into() }),
            None => Ok(()),
        }
    }

    /// Reads the ortho window (col, row, width, height) in map pixels.
    pub fn read_ortho(&self, col: i64, row: i64, width: usize, height: usize) -> GeoResult<OrthoWindow> {
        match &self.memory {
            Some(m) => m.ortho.crop(col, row, width, height),
            None => read_ortho_window(&mut self.open_ortho()?, col, row, width, height),
        }
    }

    fn read_dsm_window(&self, col: i64, row: i64, width: usize, height: usize) -> GeoResult<Dsm> {
        match &self.memory {
            Some(m) => m.dsm.crop(col, row, width, height),
            None => Dsm::read(&mut self.open_dsm()?, self.dsm_transform, col, row, width, height),
        }
    }

    /// Reads the DSM under the map window (col, row, width, height), plus `margin_m` metres on
    /// every side (so rays and bilinear lookups near the edge still find data).
    pub fn read_dsm_for_map_window(&self, col: i64, row: i64, width: usize, height: usize, margin_m: f64) -> GeoResult<Dsm> {
        let top_left = self.map_pixel_to_utm(col as f64, row as f64);
        let bottom_right = self.map_pixel_to_utm((col + width as i64) as f64, (row + height as i64) as f64);
        let (c0, r0, w, h) = self.dsm_transform.pixels_covering(top_left, bottom_right, margin_m);
        self.read_dsm_window(c0, r0, w, h)
    }

    /// Reads the whole DSM (small maps, the simulator).
    pub fn read_dsm(&self) -> GeoResult<Dsm> {
        self.read_dsm_window(0, 0, self.dsm_size.0 as usize, self.dsm_size.1 as usize)
    }
}
