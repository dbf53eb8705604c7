//! What either retrieval backend hands the rest of the pipeline.

use super::sgva::Viewport;

/// DINOv2 input side for retrieval, pixels (the authors' 336² for the RoMa DINOv2).
pub const DINOV2_RETRIEVAL_SIZE: usize = 336;

/// A score surface over a grid of cells, row-major `data[y·width + x]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Heatmap {
    /// Scores, row-major.
    pub data: Vec<f32>,
    /// Cells along x.
    pub width: usize,
    /// Cells along y.
    pub height: usize,
}

/// One retrieved candidate, between retrieval and matching. Positions are canvas pixels (the
/// search area rotated so the yaw prior points up, map GSD).
#[derive(Clone, Debug)]
pub struct Candidate {
    /// A_ret: the cosine of the tile's GeM with the query's (DINOv2), or the masked NCC of the
    /// structural descriptors (weight-free backend).
    pub score: f64,
    /// The tile on the canvas.
    pub tile: Viewport,
    /// Heading offset of the retrieval hypothesis, degrees clockwise (true yaw ≈ prior +
    /// offset; 0 for DINOv2, which ranks at the prior heading).
    pub heading_offset_deg: f64,
    /// Scale of the retrieval hypothesis (1 for DINOv2).
    pub scale: f64,
    /// The SGVA heatmap over the tile (query class token × tile patch tokens, or the NCC
    /// surface of the structural backend).
    pub heatmap: Option<Heatmap>,
    /// The cached score that shortlisted it, when the tile database served the query.
    pub database_score: Option<f64>,
    /// How far (canvas pixels) the query footprint's centre may be from `tile`'s centre, when
    /// retrieval placed the footprint itself (the structural backend's template peak); seeds
    /// the structural matcher's guided stage ([`crate::matching::AlignmentPrior`]).
    pub footprint_uncertainty_px: Option<f64>,
}
