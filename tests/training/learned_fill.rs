//! The learned fill of the pixels one camera does not see: what it learns from and how the
//! inference reads its choice.
use super::*;

#[test]
fn the_learned_fill_learns_from_its_teacher_alone_and_leaves_the_network_s_training_as_it_was() {
    // `model.learned_fill` on a fresh hnet-plan: it is built last, so every other weight starts as
    // without it; its input is detached, so one step moves every other weight exactly as without
    // it, while its own weights learn; a fresh stage barely moves the network's own output (the
    // post-processing's argmaxes would turn that into whole pixels).
    let plain = tiny(Variant::HnetPlan);
    let mut with_fill = plain.clone();
    with_fill.model = with_fill.model.with_plan(|p| p.learned_fill = 8);
    with_fill.validate().unwrap();
    let pair = render_pair(&SyntheticConfig { width: 96, height: 64, seed: 3, count: 1 }, 0);
    let (l, r) = (pair.left.unsqueeze(0), pair.right.unsqueeze(0));
    let stepped = |cfg: &RunConfig| {
        let (vs, net) = seeded(cfg);
        let before = weights_of(&vs);
        let alone = cfg.model.network_only();
        let inferred = tch::no_grad(|| net.infer_with(&alone, &l, &r, 96).disps.swap_remove(0));
        let step = train_step(&net, None, &mut Adam::new(&vs, 1e-4), &loss_config(cfg), &Batch::plain(&l, &r));
        (before, weights_of(&vs), inferred, step.unwrap())
    };
    let (_, plain_after, plain_inferred, plain_step) = stepped(&plain);
    let (fill_before, fill_after, fill_inferred, fill_step) = stepped(&with_fill);
    assert_eq!(plain_step.learned_fill, None);
    let error = fill_step.learned_fill.expect("the stage's distance to its label is logged");
    assert!(error > 0.0, "a fresh network's fills move some pixels, so the stage is off its label");
    for (name, w) in &plain_after {
        assert!(w.equal(&fill_after[name]), "{name} trained differently beside the learned fill");
    }
    let stage: Vec<&String> = fill_after.keys().filter(|n| n.starts_with("learned_fill.")).collect();
    assert_eq!(stage.len(), fill_after.len() - plain_after.len(), "the stage's weights are its own");
    assert!(stage.iter().any(|n| !fill_after[*n].equal(&fill_before[*n])), "the stage did not learn");
    let moved = disp_to_pixels(&(fill_inferred - plain_inferred).abs(), 96).max().double_value(&[]);
    assert!(moved < 0.01, "a fresh stage moved the inference by {moved} px");
    // Taught by the full post-processing, the same fresh stage is farther from its label:
    // propagation and the image-window refinement move pixels the fills leave alone.
    let mut taught_by_all = with_fill.clone();
    taught_by_all.model = taught_by_all.model.with_plan(|p| p.learned_fill_teacher = FillTeacher::Full);
    let full_error = stepped(&taught_by_all).3.learned_fill.expect("logged");
    assert!(full_error > error, "the full post-processing's label is {full_error} px away, the fills' {error} px");
}

#[test]
fn model_learned_fill_pick_decides_how_the_inference_reads_the_stage_s_choice() {
    // A fresh stage with its gate opened everywhere (bias 1: a logit of 10 − 8 = 2) and a fresh
    // query, so every candidate's score is its offset's bias: one favoured offset, 8 px to the
    // right. The top pick copies the disparity 8 px to the right; the mean blends all of them.
    let mut cfg = tiny(Variant::HnetPlan);
    cfg.model = cfg.model.with_plan(|p| p.learned_fill = 8);
    let (vs, net) = seeded(&cfg);
    let pair = render_pair(&SyntheticConfig { width: 96, height: 64, seed: 3, count: 1 }, 0);
    let (l, r) = (pair.left.unsqueeze(0), pair.right.unsqueeze(0));
    let infer = |pick: FillPick| {
        let stages = cfg.model.network_only().with_plan(|p| p.learned_fill_pick = pick);
        let disp = tch::no_grad(|| net.infer_with(&stages, &l, &r, 96).disps.swap_remove(0));
        disp_to_pixels(&disp.get(0), 96)
    };
    let closed = infer(FillPick::Top);
    let mut variables = vs.variables();
    tch::no_grad(|| {
        let _ = variables.get_mut("learned_fill.gate.bias").expect("the gate's bias").fill_(1.0);
        let favoured = signed_offsets(false).iter().position(|&o| o == 8).expect("an offset of 8 px") as i64;
        let _ = variables["learned_fill.choice.offset_bias"].get(favoured).fill_(0.1);
    });
    let (top, mean) = (infer(FillPick::Top), infer(FillPick::Mean));
    let w = closed.size()[2];
    let shifted = closed.narrow(2, 8, w - 8);
    let gap = (top.narrow(2, 0, w - 8) - &shifted).abs().max().double_value(&[]);
    assert!(gap < 1e-4, "the top pick is {gap} px off the disparity 8 px to the right");
    let blend = (mean.narrow(2, 0, w - 8) - &shifted).abs().max().double_value(&[]);
    assert!(blend > 0.1, "the mean is the favoured candidate too ({blend} px off it)");
}

#[test]
fn model_learned_fill_stay_lets_the_choice_keep_a_pixel_its_gate_opens_on() {
    // The gate opened everywhere as above; the stay candidate (offset 0) favoured: the output is
    // the stage's input, as with the gate shut. Without the key there is no such candidate.
    let mut cfg = tiny(Variant::HnetPlan);
    cfg.model = cfg.model.with_plan(|p| (p.learned_fill, p.learned_fill_stay) = (8, true));
    let (vs, net) = seeded(&cfg);
    assert!(!signed_offsets(false).contains(&0), "offset 0 is a candidate without the key");
    let pair = render_pair(&SyntheticConfig { width: 96, height: 64, seed: 3, count: 1 }, 0);
    let (l, r) = (pair.left.unsqueeze(0), pair.right.unsqueeze(0));
    let stages = cfg.model.network_only().with_plan(|p| p.learned_fill_pick = FillPick::Top);
    let infer = || tch::no_grad(|| net.infer_with(&stages, &l, &r, 96).disps.swap_remove(0));
    let closed = infer();
    let mut variables = vs.variables();
    let offsets = signed_offsets(true);
    let favour = |variables: &mut std::collections::HashMap<String, Tensor>, offset: i64| {
        let slot = offsets.iter().position(|&o| o == offset).expect("the offset") as i64;
        tch::no_grad(|| {
            let bias = variables.get_mut("learned_fill.choice.offset_bias").expect("the offsets' biases");
            let _ = bias.zero_();
            let _ = bias.get(slot).fill_(0.1);
        });
    };
    tch::no_grad(|| {
        let _ = variables.get_mut("learned_fill.gate.bias").expect("the gate's bias").fill_(1.0);
    });
    favour(&mut variables, 8);
    assert!(!infer().equal(&closed), "the open gate with the choice 8 px to the right changed nothing");
    favour(&mut variables, 0);
    assert!(infer().equal(&closed), "the open gate with the stay candidate favoured moved the disparity");
}
