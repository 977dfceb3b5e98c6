//! Tests of run configs: presets, the shipped configs, overrides and the errors that name a bad key.
use super::*;

#[test]
fn every_variant_has_a_valid_preset() {
    for v in Variant::ALL {
        RunConfig::for_variant(v).validate().unwrap();
    }
}

#[test]
fn every_shipped_config_loads_and_names_its_variant() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let run = RunConfig::load(&path).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
        let stem = path.file_stem().unwrap().to_string_lossy().into_owned();
        if let Ok(v) = stem.parse::<Variant>() {
            assert_eq!(run.variant, v);
            assert_eq!(run.model, ModelConfig::preset(v));
            assert_eq!((run.train.width, run.train.height, run.train.batch_size, run.train.epochs), (640, 192, 8, 20));
        }
        n += 1;
    }
    assert!(n >= Variant::ALL.len() + 2);
}

#[test]
fn variant_and_data_are_parsed_once_and_bad_values_named() {
    let run = RunConfig::from_json(r#"{"variant":"hnet-plan","data":"pairs:/rig"}"#, "t").unwrap();
    assert_eq!((run.variant, run.data), (Variant::HnetPlan, DataSource::Pairs("/rig".into())));
    let err = format!("{:#}", RunConfig::from_json(r#"{"variant":"hnet-pln"}"#, "t").unwrap_err());
    assert!(err.contains("variant") && err.contains("hnet-pln") && err.contains("hnet-plan"), "{err}");
    let err = format!("{:#}", RunConfig::from_json(r#"{"variant":"hnet","data":"kitti"}"#, "t").unwrap_err());
    assert!(err.contains("`data`") && err.contains("needs a folder"), "{err}");
    // The synthetic world's rigs are a setting of that world alone.
    let rigs = RunConfig::from_json(r#"{"variant":"hnet","train":{"synthetic_baseline_min":0.5}}"#, "t").unwrap();
    assert_eq!((rigs.train.synthetic_baseline_min, rigs.data), (0.5, DataSource::Synthetic));
}

#[test]
fn overrides_apply_and_bad_keys_are_named() {
    let run =
        RunConfig::from_json(r#"{"variant":"hnet","model":{"sinkhorn_iters":3},"train":{"width":320}}"#, "t").unwrap();
    assert_eq!(run.model.sinkhorn_iters, 3);
    assert_eq!(run.train.width, 320);
    let err = |s: &str| format!("{:#}", RunConfig::from_json(s, "cfg.json").unwrap_err());
    assert!(err(r#"{"variant":"hnet","model":{"sinkhorn_iter":3}}"#).contains("sinkhorn_iter"));
    assert!(err(r#"{"variant":"hnet","train":{"bogus":1}}"#).contains("bogus"));
    assert!(err(r#"{"variant":"resnet-xl"}"#).contains("resnet-xl"));
    assert!(err(r#"{"variant":"hnet","model":{"sinkhorn_iters":-2}}"#).contains("sinkhorn_iters"));
    assert!(err(r#"{"variant":"hnet","extra":1}"#).contains("extra"));
    let wrong_type = err(r#"{"variant":"hnet","model":{"sinkhorn_iters":"ten"}}"#);
    assert!(wrong_type.contains("cfg.json") && wrong_type.contains("`sinkhorn_iters`"), "{wrong_type}");
}

#[test]
fn wrong_types_and_out_of_range_values_name_the_key() {
    let err = |s: &str| format!("{:#}", RunConfig::from_json(s, "cfg.json").unwrap_err());
    for (json, key) in [
        (r#"{"variant":"hnet","train":{"width":"wide"}}"#, "width"),
        (r#"{"variant":"hnet","train":{"batch_size":2.5}}"#, "batch_size"),
        (r#"{"variant":"hnet","train":{"epochs":-1}}"#, "epochs"),
        (r#"{"variant":"hnet","train":{"epochs":0}}"#, "train.epochs"),
        (r#"{"variant":"hnet","train":{"height":0}}"#, "train.height"),
        (r#"{"variant":"hnet","train":{"batch_size":0}}"#, "train.batch_size"),
        (r#"{"variant":"hnet","train":{"lr":-0.1}}"#, "train.lr"),
        (r#"{"variant":"hnet","train":{"flip_prob":1.5}}"#, "train.flip_prob"),
        (r#"{"variant":"hnet","train":{"smoothness":-1}}"#, "train.smoothness"),
        (r#"{"variant":"hnet","train":{"lr_decay":0}}"#, "train.lr_decay"),
        (r#"{"variant":"hnet","train":{"synthetic_train":0}}"#, "train.synthetic_train"),
        (r#"{"variant":"hnet","model":{"disparity_band":2}}"#, "model.disparity_band"),
        (r#"{"variant":"hnet","model":{"sinkhorn_eps":0}}"#, "model.sinkhorn_eps"),
        (r#"{"variant":"hnet","model":{"encoder_attention":[7]}}"#, "model.encoder_attention"),
        (r#"{"variant":"hnet","model":{"encoder_attention":"all"}}"#, "encoder_attention"),
        (r#"{"variant":"se-sd","model":{"occlusion_bin":true}}"#, "model.occlusion_bin"),
        (r#"{"variant":"se-sd","model":{"attention_disparity":true}}"#, "model.attention_disparity"),
        (r#"{"variant":"se-sd-eg-mnl","model":{"attention_disparity":true}}"#, "model.attention_disparity"),
        (r#"{"variant":"hnet","model":{"border_fill":true}}"#, "model.border_fill"),
        (r#"{"variant":"hnet","model":{"median_filter":5}}"#, "model.median_filter"),
        (r#"{"variant":"hnet-plan","model":{"median_filter":4}}"#, "model.median_filter"),
        (r#"{"variant":"hnet-plan","model":{"propagation_jumps":[32,0]}}"#, "model.propagation_jumps"),
        (r#"{"variant":"hnet-plan","model":{"propagation_jumps":[]}}"#, "model.propagation_jumps"),
        (r#"{"variant":"hnet-plan","model":{"lr_check":-1}}"#, "model.lr_check"),
        (r#"{"variant":"hnet","model":{"lr_check":1}}"#, "model.lr_check"),
        (r#"{"variant":"hnet","model":{"edge_refinement":16}}"#, "model.edge_refinement"),
        (r#"{"variant":"hnet","model":{"learned_fill":16}}"#, "model.learned_fill"),
        (r#"{"variant":"hnet-plan","model":{"learned_fill":65}}"#, "model.learned_fill"),
        (r#"{"variant":"hnet-plan","model":{"learned_fill":8,"lr_check":0,"border_fill":false}}"#, "model.lr_check"),
        (r#"{"variant":"hnet-plan","model":{"learned_fill":8,"learned_fill_teacher":"sgbm"}}"#, "learned_fill_teacher"),
        (r#"{"variant":"hnet","model":{"learned_fill_teacher":"full"}}"#, "model.learned_fill_teacher"),
        (r#"{"variant":"hnet-plan","model":{"learned_fill":8,"learned_fill_pick":"argmax"}}"#, "learned_fill_pick"),
        (r#"{"variant":"hnet","model":{"learned_fill_pick":"top"}}"#, "model.learned_fill_pick"),
        (r#"{"variant":"hnet","model":{"learned_fill_stay":true}}"#, "model.learned_fill_stay"),
        (r#"{"variant":"hnet-plan","model":{"learned_fill_stay":true}}"#, "model.learned_fill"),
        (r#"{"variant":"hnet-plan","model":{"edge_refinement":65}}"#, "model.edge_refinement"),
        (r#"{"variant":"hnet-plan","model":{"fine_features":16}}"#, "train.proxy_weight"),
        (r#"{"variant":"hnet-plan","train":{"proxy_fill":true}}"#, "train.proxy_weight"),
        (r#"{"variant":"hnet-plan","train":{"candidate_choice":1}}"#, "model.fine_features"),
        (r#"{"variant":"hnet-plan","train":{"candidate_choice":-1}}"#, "train.candidate_choice"),
        (r#"{"variant":"hnet","train":{"census_weight":-0.5}}"#, "train.census_weight"),
        (r#"{"variant":"hnet-plan","train":{"proxy_full_only":true}}"#, "train.proxy_weight"),
        (r#"{"variant":"hnet","train":{"proxy_teacher":"matcher"}}"#, "train.proxy_weight"),
        (r#"{"variant":"hnet","train":{"proxy_weight":0.5}}"#, "train.proxy_teacher"),
        (
            r#"{"variant":"hnet-plan","train":{"proxy_fill":true,"proxy_weight":1},"model":{"lr_check":0}}"#,
            "model.lr_check",
        ),
        (r#"{"variant":"hnet-plan","model":{"edge_cost_radius":2}}"#, "model.edge_refinement"),
        (r#"{"variant":"hnet-plan","train":{"proxy_min_texture":0.01}}"#, "train.proxy_weight"),
        (r#"{"variant":"hnet-plan","train":{"proxy_decides_repeated":true}}"#, "train.proxy_weight"),
        (r#"{"variant":"hnet-plan","train":{"proxy_weight":0.5,"proxy_min_texture":-0.1}}"#, "train.proxy_min_texture"),
        (r#"{"variant":"hnet","train":{"smoothness_order":"third"}}"#, "smoothness_order"),
        (r#"{"variant":"hnet-plan","model":{"window_min_texture":0.9}}"#, "model.window_min_texture"),
        (
            r#"{"variant":"hnet-plan","model":{"window_min_texture":0.01,"refine_image_patch":0,"propagation_rounds":0}}"#,
            "model.window_min_texture",
        ),
        (r#"{"variant":"hnet","model":{"window_min_texture":0.01}}"#, "model.window_min_texture"),
        (r#"{"variant":"hnet-plan","model":{"edge_refinement":8,"edge_cost_radius":9}}"#, "model.edge_cost_radius"),
        (r#"{"variant":"hnet-plan","model":{"edge_refinement":8,"edge_cost_readout":true}}"#, "model.edge_cost_radius"),
        (r#"{"variant":"hnet-plan","model":{"gru_iterations":9}}"#, "model.gru_iterations"),
        (r#"{"variant":"hnet-plan","model":{"fine_inference_rounds":2}}"#, "model.fine_features"),
        (
            r#"{"variant":"hnet-plan","model":{"fine_features":8,"fine_inference_rounds":9}}"#,
            "model.fine_inference_rounds",
        ),
        (r#"{"variant":"hnet","model":{"fine_inference_rounds":2}}"#, "model.plan_readout"),
        (r#"{"variant":"hnet-plan","model":{"fine_inference_jumps":[1]}}"#, "model.fine_features"),
        (
            r#"{"variant":"hnet-plan","model":{"fine_features":8,"fine_inference_jumps":[2,0]}}"#,
            "model.fine_inference_jumps",
        ),
        (r#"{"variant":"hnet-plan","train":{"refinement_lr_scale":0}}"#, "train.refinement_lr_scale"),
        (r#"{"variant":"hnet","train":{"cross_view_lr_scale":101}}"#, "train.cross_view_lr_scale"),
        (r#"{"variant":"hnet-plan","train":{"learned_fill_lr_scale":0}}"#, "train.learned_fill_lr_scale"),
        (r#"{"variant":"hnet-plan","train":{"learned_fill_choice_where_open":true}}"#, "model.learned_fill"),
        (
            r#"{"variant":"hnet-plan","model":{"learned_fill":8},"train":{"learned_fill_choice_open_apart":true}}"#,
            "train.learned_fill_choice_where_open",
        ),
        (r#"{"variant":"hnet","train":{"right_shift_px":-1}}"#, "train.right_shift_px"),
        (r#"{"variant":"hnet","train":{"width":320,"right_shift_px":160}}"#, "train.right_shift_px"),
        (r#"{"variant":"hnet","train":{"synthetic_baseline_min":0}}"#, "train.synthetic_baseline_min"),
        (r#"{"variant":"hnet","train":{"synthetic_baseline_min":1.5}}"#, "train.synthetic_baseline_min"),
        (
            r#"{"variant":"hnet","data":"pairs:/rig","train":{"synthetic_baseline_min":0.5}}"#,
            "train.synthetic_baseline_min",
        ),
        (r#"{"variant":"hnet","model":{"gru_iterations":2}}"#, "model.gru_iterations"),
    ] {
        let e = err(json);
        assert!(e.contains(key) && e.contains("cfg.json"), "{json}: {e}");
    }
}
