//! Spatially balanced sampling of matches over the query image.

use crate::matching::Match;

/// Up to `count` matches spread over a `grid × grid` partition of the query image
/// (`size` = width, height in pixels): each cell first contributes its most confident matches
/// up to an equal quota, then the remaining slots go to the most confident of the rest.
/// Deterministic; the result is sorted by decreasing confidence.
pub fn balanced_sample(matches: &[Match], size: [usize; 2], grid: usize, count: usize) -> Vec<Match> {
    if matches.len() <= count {
        let mut all = matches.to_vec();
        all.sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
        return all;
    }
    let g = grid.max(1);
    let cell = |m: &Match| {
        let cx = ((m.query[0] / size[0].max(1) as f32 * g as f32) as usize).min(g - 1);
        let cy = ((m.query[1] / size[1].max(1) as f32 * g as f32) as usize).min(g - 1);
        cy * g + cx
    };
    let mut order: Vec<usize> = (0..matches.len()).collect();
    order.sort_by(|&a, &b| matches[b].confidence.total_cmp(&matches[a].confidence));
    let quota = count / (g * g);
    let mut used = vec![0usize; g * g];
    let mut taken = vec![false; matches.len()];
    let mut out = Vec::with_capacity(count);
    for &i in &order {
        let c = cell(&matches[i]);
        if used[c] < quota {
            used[c] += 1;
            taken[i] = true;
            out.push(matches[i]);
        }
    }
    for &i in &order {
        if out.len() >= count {
            break;
        }
        if !taken[i] {
            out.push(matches[i]);
        }
    }
    out.sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
    out
}
