/// The RoMa matcher inside the localizer (`matching.matcher = roma`): one demo query with the
/// fixture's tiny random model, so the matches are meaningless; what is checked is the plumbing
/// (crop and query through `match_images`, the threshold-balanced sample, the pixel frames the
/// later stages read).
#[test]
fn localizer_runs_the_roma_matcher() {
    use scc_loc::pipeline::{Localizer, LocalizerConfig, MatcherKind, PipelineError, QueryInput};
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("demo/scene");
    let region = scc_loc::geo::region::Region::load(&root, "demo").unwrap();
    let q = scc_loc::geo::query::load_queries(&root, "test", "demo").unwrap().remove(0).unwrap();
    let image = scc_loc::imaging::load_image(&q.image_path).unwrap();
    let mut cfg = LocalizerConfig::default();
    cfg.retrieval.top_n = 1;
    cfg.matching.num_matches = 300;
    cfg.matching.roma_coarse = CFG.coarse;
    cfg.matching.roma_fine = CFG.fine;
    let roma = RomaMatcher::from_bytes(ctx, FIXTURE, std::path::Path::new("fixture"), Localizer::roma_config(&cfg.matching)).unwrap();
    // Without the matcher the config is refused up front.
    let mut needs = cfg.clone();
    needs.matching.matcher = MatcherKind::Roma;
    assert!(matches!(Localizer::new(ctx, needs, None), Err(PipelineError::NoRoma { .. })));
    let loc = Localizer::new(ctx, cfg, Some(dino(ctx, &st))).unwrap().with_roma(roma).unwrap();
    assert_eq!(loc.config.matching.matcher, MatcherKind::Roma);
    let (e, n) = (q.meta.lat, q.meta.lon);
    let (te, tn) = scc_loc::geo::utm::wgs84_to_utm(e, n, region.zone);
    let l = loc.localize(&region, &QueryInput { name: q.meta.name.clone(), image, meta: q.meta.clone(), prior: (te, tn) }, false);
    assert_eq!(l.candidates.len(), 1, "{:?}", l.error);
    let c = &l.candidates[0];
    assert!(c.failure.as_deref().map_or(true, |f| !f.starts_with("matching")), "{:?}", c.failure);
    assert_eq!(c.raw_matches, 300, "sampled matches");
    assert!(l.stage_time_s.contains_key("matching"));
}

