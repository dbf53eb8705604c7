//! Pairs laid out like `data/mmim` (multimodal image matching database of Jiang et
//! al., Information Fusion 73, 2021): `CATEGORY/PAIR/{fixed.png, moving.png, gt.json}`.

use std::path::{Path, PathBuf};

/// Errors reading a pair folder.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A folder or file could not be read.
    #[error("cannot read {path}: {message}")]
    Io {
        /// The path.
        path: String,
        /// The OS message.
        message: String,
    },
    /// gt.json did not parse.
    #[error("{path}: invalid gt.json: {message}")]
    Json {
        /// The file.
        path: String,
        /// serde's message.
        message: String,
    },
}

/// Ground truth of one pair, in gt.json's convention: 0-based pixel coordinates with pixel
/// (0, 0) centred at (0, 0) (our matches use centres at +0.5: see [`to_gt_convention`]).
#[derive(Clone, Debug, serde::Deserialize)]
pub struct GroundTruth {
    /// Moving→fixed homography, column vectors, row-major 3×3.
    pub homography_moving_to_fixed: [[f64; 3]; 3],
    /// Landmarks in the fixed image.
    pub landmarks_fixed: Vec<[f64; 2]>,
    /// The same landmarks in the moving image.
    pub landmarks_moving: Vec<[f64; 2]>,
    /// Modality of the fixed image.
    #[serde(default)]
    pub fixed_modality: String,
    /// Modality of the moving image.
    #[serde(default)]
    pub moving_modality: String,
}

/// One pair folder.
#[derive(Clone, Debug)]
pub struct Pair {
    /// Category (the parent folder name, e.g. `VIS_IR`).
    pub category: String,
    /// Pair name (its folder name).
    pub name: String,
    /// `fixed.png`.
    pub fixed: PathBuf,
    /// `moving.png`.
    pub moving: PathBuf,
    /// Parsed `gt.json`.
    pub gt: GroundTruth,
}

fn io(path: &Path, e: std::io::Error) -> DatasetError {
    DatasetError::Io { path: path.display().to_string(), message: e.to_string() }
}

fn sorted_dirs(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir).map_err(|e| io(dir, e))?.filter_map(|e| e.ok()).map(|e| e.path()).filter(|p| p.is_dir()).collect();
    v.sort();
    Ok(v)
}

/// Reads one pair folder.
pub fn read_pair(dir: &Path, category: &str) -> Result<Pair, DatasetError> {
    let gt_path = dir.join("gt.json");
    let text = std::fs::read_to_string(&gt_path).map_err(|e| io(&gt_path, e))?;
    let gt: GroundTruth = serde_json::from_str(&text).map_err(|e| DatasetError::Json { path: gt_path.display().to_string(), message: e.to_string() })?;
    Ok(Pair {
        category: category.to_string(),
        name: dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        fixed: dir.join("fixed.png"),
        moving: dir.join("moving.png"),
        gt,
    })
}

/// Every pair under `root` (`root/CATEGORY/PAIR/gt.json`), sorted by category and name.
/// Folders without a gt.json are skipped.
pub fn read_dataset(root: &Path) -> Result<Vec<Pair>, DatasetError> {
    let mut out = Vec::new();
    for cat in sorted_dirs(root)? {
        let cname = cat.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        for pd in sorted_dirs(&cat)? {
            if pd.join("gt.json").is_file() {
                out.push(read_pair(&pd, &cname)?);
            }
        }
    }
    Ok(out)
}

/// Applies a row-major 3×3 homography (column vectors) to a point.
pub fn apply(h: &[[f64; 3]; 3], p: [f64; 2]) -> [f64; 2] {
    let x = h[0][0] * p[0] + h[0][1] * p[1] + h[0][2];
    let y = h[1][0] * p[0] + h[1][1] * p[1] + h[1][2];
    let w = h[2][0] * p[0] + h[2][1] * p[1] + h[2][2];
    [x / w, y / w]
}

/// Converts a homography between pixel-centre-at-+0.5 coordinates (ours) to gt.json's
/// centre-at-0 coordinates: `T(−½) · H · T(+½)`.
pub fn to_gt_convention(h: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    conjugate(h, -0.5)
}

/// The inverse of [`to_gt_convention`]: `T(+½) · H · T(−½)`.
pub fn from_gt_convention(h: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    conjugate(h, 0.5)
}

fn conjugate(h: &[[f64; 3]; 3], t: f64) -> [[f64; 3]; 3] {
    let a = [[1.0, 0.0, t], [0.0, 1.0, t], [0.0, 0.0, 1.0]];
    let b = [[1.0, 0.0, -t], [0.0, 1.0, -t], [0.0, 0.0, 1.0]];
    mul(&mul(&a, h), &b)
}

/// 3×3 product.
pub fn mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut o = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            o[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    o
}

/// Landmark RMSE (pixels) of a moving→fixed homography in gt.json's convention.
pub fn landmark_rmse(gt: &GroundTruth, h: &[[f64; 3]; 3]) -> f64 {
    let n = gt.landmarks_moving.len().min(gt.landmarks_fixed.len()).max(1);
    let ss: f64 = gt
        .landmarks_moving
        .iter()
        .zip(&gt.landmarks_fixed)
        .map(|(m, f)| {
            let p = apply(h, *m);
            (p[0] - f[0]).powi(2) + (p[1] - f[1]).powi(2)
        })
        .sum();
    (ss / n as f64).sqrt()
}
