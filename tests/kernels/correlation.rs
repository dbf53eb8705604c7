use scc_loc::cpu::correlation as cref;
use scc_loc::gpu::correlation::{self, Along};
use scc_loc::gpu::{DType, Tensor};

use crate::common::{assert_close, ctx, rng, POISON};

fn poisoned(shape: &[usize]) -> Tensor {
    let t = Tensor::empty(ctx(), "out", shape, DType::F32).unwrap();
    t.fill_u32(ctx(), POISON);
    t
}

#[test]
fn corr_all_and_best_match_cpu() {
    let ctx = ctx();
    let mut r = rng("corr_all");
    // Not multiples of the 4x4 register tile or the 8x8 workgroup.
    let (c, ha, wa, hb, wb) = (37usize, 13usize, 11usize, 9usize, 17usize);
    let a = r.vec_f32(c * ha * wa, -1.0, 1.0);
    let b = r.vec_f32(c * hb * wb, -1.0, 1.0);
    let ta = Tensor::from_f32(ctx, "a", &[c, ha, wa], &a).unwrap();
    let tb = Tensor::from_f32(ctx, "b", &[c, hb, wb], &b).unwrap();
    let s = poisoned(&[ha * wa, hb * wb]);
    correlation::corr_all_into(ctx, &ta, &tb, &s).unwrap();
    let sw = cref::corr_all(&a, &b, c, ha * wa, hb * wb);
    let got = s.to_f32(ctx).unwrap();
    assert_close("corr_all", &got, &sw, 1e-5);

    for (along, lines, len, ls, es, gw) in [(Along::Rows, ha * wa, hb * wb, hb * wb, 1, wb), (Along::Cols, hb * wb, ha * wa, 1, hb * wb, wa)] {
        let o = poisoned(&[lines, 4]);
        correlation::best_along_into(ctx, &s, along, gw, 1, 0.5, &o).unwrap();
        // Reduce the GPU's own S so the comparison isolates this kernel.
        let want = cref::best_along(&got, lines, len, ls, es, gw, 1, 0.5);
        let want: Vec<f32> = want.iter().flat_map(|b| [b.arg as f32, b.best, b.second, b.mass]).collect();
        assert_close("best_along", &o.to_f32(ctx).unwrap(), &want, 1e-5);
    }

    // A matrix whose rows are whole vec4s (96 columns) takes the four-per-load kernels: the
    // same bits as the one-per-load kernel, and the CPU reference.
    let (hb, wb) = (8usize, 12usize);
    let b = r.vec_f32(c * hb * wb, -1.0, 1.0);
    let tb = Tensor::from_f32(ctx, "b", &[c, hb, wb], &b).unwrap();
    let s = correlation::corr_all(ctx, &ta, &tb).unwrap();
    let got = s.to_f32(ctx).unwrap();
    for (along, lines, len, ls, es, gw) in [(Along::Rows, ha * wa, hb * wb, hb * wb, 1, wb), (Along::Cols, hb * wb, ha * wa, 1, hb * wb, wa)] {
        let (o4, o1) = (poisoned(&[lines, 4]), poisoned(&[lines, 4]));
        correlation::best_along_into(ctx, &s, along, gw, 1, 0.5, &o4).unwrap();
        correlation::best_along_into_as(ctx, &s, along, gw, 1, 0.5, &o1, true).unwrap();
        let (g4, g1) = (o4.to_f32(ctx).unwrap(), o1.to_f32(ctx).unwrap());
        assert_eq!(
            g4.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            g1.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            "best_along {along:?}: vec4 vs scalar kernel"
        );
        let want = cref::best_along(&got, lines, len, ls, es, gw, 1, 0.5);
        let want: Vec<f32> = want.iter().flat_map(|b| [b.arg as f32, b.best, b.second, b.mass]).collect();
        assert_close("best_along (vec4 rows)", &g4, &want, 1e-5);
    }
}

#[test]
fn corr_local_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("corr_local");
    let (c, h1, w1, h2, w2, rad) = (11usize, 23usize, 19usize, 17usize, 29usize, 3usize);
    let f1 = r.vec_f32(c * h1 * w1, -1.0, 1.0);
    let f2 = r.vec_f32(c * h2 * w2, -1.0, 1.0);
    let t1 = Tensor::from_f32(ctx, "f1", &[c, h1, w1], &f1).unwrap();
    let t2 = Tensor::from_f32(ctx, "f2", &[c, h2, w2], &f2).unwrap();
    // Points inside, near and beyond the borders (taps outside count as zero).
    let pts: Vec<[f32; 4]> = (0..37)
        .map(|_| {
            [
                r.uniform_f32(-1.0, w1 as f32 + 1.0),
                r.uniform_f32(-1.0, h1 as f32 + 1.0),
                r.uniform_f32(-2.0, w2 as f32 + 2.0),
                r.uniform_f32(-2.0, h2 as f32 + 2.0),
            ]
        })
        .collect();
    let k = 2 * rad + 1;
    let o = poisoned(&[pts.len(), k * k]);
    correlation::corr_local_into(ctx, &t1, &t2, &pts, rad, &o).unwrap();
    assert_close("corr_local", &o.to_f32(ctx).unwrap(), &cref::corr_local(&f1, h1, w1, &f2, h2, w2, c, &pts, rad), 1e-5);
}

#[test]
fn corr_patch_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("corr_patch");
    let (c, h1, w1, h2, w2, rad, patch, step) = (5usize, 21usize, 26usize, 24usize, 19usize, 2usize, 3usize, 2usize);
    let f1 = r.vec_f32(c * h1 * w1, 0.0, 1.0);
    let f2 = r.vec_f32(c * h2 * w2, 0.0, 1.0);
    let t1 = Tensor::from_f32(ctx, "f1", &[c, h1, w1], &f1).unwrap();
    let t2 = Tensor::from_f32(ctx, "f2", &[c, h2, w2], &f2).unwrap();
    let pts: Vec<[f32; 4]> = (0..23)
        .map(|_| [r.uniform_f32(0.0, w1 as f32), r.uniform_f32(0.0, h1 as f32), r.uniform_f32(-1.0, w2 as f32 + 1.0), r.uniform_f32(-1.0, h2 as f32 + 1.0)])
        .collect();
    let k = 2 * rad + 1;
    let o = poisoned(&[pts.len(), k * k]);
    correlation::corr_patch_into(ctx, &t1, &t2, &pts, rad, patch, step, &o).unwrap();
    // ZNCC of sums over 245 products: f32 accumulation against the f64 reference.
    let want = cref::corr_patch(&f1, h1, w1, &f2, h2, w2, c, &pts, rad, patch, step);
    let whole = o.to_f32(ctx).unwrap();
    assert_close("corr_patch", &whole, &want, 1e-4);
    // In chunks of 5 points (the last one short): the same bits as one chunk.
    let oc = poisoned(&[pts.len(), k * k]);
    correlation::corr_patch_into_chunked(ctx, &t1, &t2, &pts, rad, patch, step, &oc, Some(5)).unwrap();
    assert_eq!(
        oc.to_f32(ctx).unwrap().iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        whole.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        "chunked corr_patch"
    );
    // Channel counts that fill whole texel groups and leave one channel in the last.
    for c in [4usize, 9] {
        let f1 = r.vec_f32(c * h1 * w1, -1.0, 1.0);
        let f2 = r.vec_f32(c * h2 * w2, -1.0, 1.0);
        let t1 = Tensor::from_f32(ctx, "f1", &[c, h1, w1], &f1).unwrap();
        let t2 = Tensor::from_f32(ctx, "f2", &[c, h2, w2], &f2).unwrap();
        let o = poisoned(&[pts.len(), k * k]);
        correlation::corr_patch_into(ctx, &t1, &t2, &pts, rad, patch, step, &o).unwrap();
        assert_close(&format!("corr_patch C={c}"), &o.to_f32(ctx).unwrap(), &cref::corr_patch(&f1, h1, w1, &f2, h2, w2, c, &pts, rad, patch, step), 1e-4);
    }
}

/// Points spread over map 2 (`margin` cells beyond its edges), template centres anywhere in
/// map 1.
fn patch_points(r: &mut scc_loc::util::rng::Rng, n: usize, w1: usize, h1: usize, w2: usize, h2: usize, margin: f32) -> Vec<[f32; 4]> {
    (0..n)
        .map(|_| {
            [
                r.uniform_f32(0.0, w1 as f32),
                r.uniform_f32(0.0, h1 as f32),
                r.uniform_f32(-margin, w2 as f32 + margin),
                r.uniform_f32(-margin, h2 as f32 + margin),
            ]
        })
        .collect()
}

#[test]
fn corr_patch_row_kernels_match_cpu_and_the_generic_kernel() {
    let ctx = ctx();
    let mut r = rng("corr_patch rows");
    for &(rmax, patch, step, entry) in correlation::ROW_KERNELS {
        // Radii the kernel serves: its largest and a smaller one; 9 channels (three texel
        // layers, one channel in the last) and 5. Map 2 large enough for interior windows.
        for (rad, c) in [(rmax, 9usize), (rmax.saturating_sub(2).max(1), 5)] {
            assert_eq!(correlation::row_kernel(rad, patch, step).map(|k| k.0 >= rad), Some(true), "{entry} serves r = {rad}");
            let span = 2 * rmax + 2 * patch * step + 1;
            let (h1, w1, h2, w2) = (23usize, 27usize, span + 9, span + 14);
            let f1 = r.vec_f32(c * h1 * w1, 0.0, 1.0);
            let f2 = r.vec_f32(c * h2 * w2, 0.0, 1.0);
            let t1 = Tensor::from_f32(ctx, "f1", &[c, h1, w1], &f1).unwrap();
            let t2 = Tensor::from_f32(ctx, "f2", &[c, h2, w2], &f2).unwrap();
            let pts = patch_points(&mut r, 41, w1, h1, w2, h2, 2.0);
            let k = 2 * rad + 1;
            let (rows, generic) = (poisoned(&[pts.len(), k * k]), poisoned(&[pts.len(), k * k]));
            let (map1, map) = (correlation::pack_map(ctx, &t1).unwrap(), correlation::pack_map(ctx, &t2).unwrap());
            let id = correlation::TemplateFrame::IDENTITY;
            correlation::corr_patch_packed_into(ctx, &map1, &map, &id, &pts, rad, patch, step, &rows, &correlation::CorrPatchOpts::default()).unwrap();
            correlation::corr_patch_packed_into(
                ctx,
                &map1,
                &map,
                &id,
                &pts,
                rad,
                patch,
                step,
                &generic,
                &correlation::CorrPatchOpts { generic: true, ..Default::default() },
            )
            .unwrap();
            let want = cref::corr_patch(&f1, h1, w1, &f2, h2, w2, c, &pts, rad, patch, step);
            let (gr, gg) = (rows.to_f32(ctx).unwrap(), generic.to_f32(ctx).unwrap());
            assert_close(&format!("{entry} r={rad} C={c}"), &gr, &want, 1e-4);
            assert_close(&format!("{entry} r={rad} C={c} vs generic"), &gr, &gg, 1e-4);
        }
    }
    // No row kernel for other template shapes or larger radii: the generic kernel.
    assert_eq!(correlation::row_kernel(2, 2, 2), None);
    assert_eq!(correlation::row_kernel(25, 3, 2), None);
}

#[test]
fn corr_patch_through_a_template_frame_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("corr_patch framed");
    let (h1, w1, h2, w2) = (31usize, 37usize, 29usize, 33usize);
    // A rotation, scale, shift and mild perspective (template-frame cells → map-1 cells), and
    // orientation groups of 9 (one group, then two of C = 18) or none.
    let t = r.uniform_f32(-0.3, 0.3);
    let s = r.uniform_f32(0.9, 1.1);
    let homography = [s * t.cos(), -s * t.sin(), r.uniform_f32(-3.0, 3.0), s * t.sin(), s * t.cos(), r.uniform_f32(-3.0, 3.0), 1e-4, -2e-4, 1.0];
    for (c, bins, shift) in [(9usize, 9usize, r.uniform_f32(-1.7, 1.7)), (18, 9, -0.4), (5, 0, 0.0)] {
        let frame = correlation::TemplateFrame { homography, bins, bin_shift: shift };
        let f1 = r.vec_f32(c * h1 * w1, 0.0, 1.0);
        let f2 = r.vec_f32(c * h2 * w2, 0.0, 1.0);
        let t1 = Tensor::from_f32(ctx, "f1", &[c, h1, w1], &f1).unwrap();
        let t2 = Tensor::from_f32(ctx, "f2", &[c, h2, w2], &f2).unwrap();
        let pts = patch_points(&mut r, 29, w1, h1, w2, h2, 1.0);
        // A row-kernel shape (4, 3, 2) and a generic one (2, 2, 1).
        let (map1, map) = (correlation::pack_map(ctx, &t1).unwrap(), correlation::pack_map(ctx, &t2).unwrap());
        for (rad, patch, step) in [(4usize, 3usize, 2usize), (2, 2, 1)] {
            let want = cref::corr_patch_framed(&f1, h1, w1, &f2, h2, w2, c, &pts, rad, patch, step, &frame);
            let k = 2 * rad + 1;
            // The texture gather (C <= 12) and the storage-buffer one (C = 18, or forced).
            for generic in [false, true] {
                let o = poisoned(&[pts.len(), k * k]);
                correlation::corr_patch_packed_into(
                    ctx,
                    &map1,
                    &map,
                    &frame,
                    &pts,
                    rad,
                    patch,
                    step,
                    &o,
                    &correlation::CorrPatchOpts { generic, ..Default::default() },
                )
                .unwrap();
                assert_close(&format!("corr_patch framed C={c} bins={bins} r={rad} P={patch} generic={generic}"), &o.to_f32(ctx).unwrap(), &want, 1e-4);
            }
        }
    }
    // The identity frame is the plain template match.
    let c = 9;
    let f1 = r.vec_f32(c * h1 * w1, 0.0, 1.0);
    let f2 = r.vec_f32(c * h2 * w2, 0.0, 1.0);
    let pts = patch_points(&mut r, 11, w1, h1, w2, h2, 1.0);
    let framed = cref::corr_patch_framed(&f1, h1, w1, &f2, h2, w2, c, &pts, 3, 4, 3, &correlation::TemplateFrame::IDENTITY);
    assert_eq!(framed, cref::corr_patch(&f1, h1, w1, &f2, h2, w2, c, &pts, 3, 4, 3));
    // A frame that is not finite, or channels that are not whole orientation groups, are errors.
    let t1 = correlation::pack_map(ctx, &Tensor::from_f32(ctx, "f1", &[c, h1, w1], &f1).unwrap()).unwrap();
    let map = correlation::pack_map(ctx, &Tensor::from_f32(ctx, "f2", &[c, h2, w2], &f2).unwrap()).unwrap();
    let bad = correlation::TemplateFrame { homography: [f32::NAN; 9], ..correlation::TemplateFrame::IDENTITY };
    assert!(correlation::corr_patch_packed(ctx, &t1, &map, &bad, &pts, 1, 1, 1).is_err());
    let groups = correlation::TemplateFrame { bins: 4, ..correlation::TemplateFrame::IDENTITY };
    let e = correlation::corr_patch_packed(ctx, &t1, &map, &groups, &pts, 1, 1, 1).unwrap_err().to_string();
    assert!(e.contains("9 channels are not whole groups of 4"), "{e}");
}

#[test]
fn template_ncc_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("template_ncc");
    let (c, th, tw, h, w) = (4usize, 7usize, 9usize, 23usize, 31usize);
    let t = r.vec_f32(c * th * tw, 0.0, 1.0);
    let mask: Vec<f32> = (0..th * tw).map(|_| if r.below(5) == 0 { 0.0 } else { 1.0 }).collect();
    let map = r.vec_f32(c * h * w, 0.0, 1.0);
    let tt = Tensor::from_f32(ctx, "t", &[c, th, tw], &t).unwrap();
    let tm = Tensor::from_f32(ctx, "mask", &[th, tw], &mask).unwrap();
    let tmap = Tensor::from_f32(ctx, "map", &[c, h, w], &map).unwrap();
    // A window that runs past the map's right and bottom edges.
    let (origin, win) = ([3usize, 2usize], [26usize, 19usize]);
    let o = poisoned(&[win[1], win[0]]);
    correlation::template_ncc_into(ctx, &tt, &tm, &tmap, origin, &o).unwrap();
    assert_close("template_ncc", &o.to_f32(ctx).unwrap(), &cref::template_ncc(&t, &mask, th, tw, &map, h, w, c, origin, win), 1e-4);
}

#[test]
fn channel_mismatch_is_an_error() {
    let ctx = ctx();
    let a = Tensor::from_f32(ctx, "a", &[2, 2, 2], &[0.0; 8]).unwrap();
    let b = Tensor::from_f32(ctx, "b", &[3, 2, 2], &[0.0; 12]).unwrap();
    let e = correlation::corr_all(ctx, &a, &b).unwrap_err().to_string();
    assert!(e.contains("A has 2, B has 3"), "{e}");
}
