//! Tests of [`super::MutualAttention`]: matching kinds, scopes, starts and the disparity input.
use super::*;
use tch::{Device, Kind};

fn block(vs: &nn::VarStore, matching: Matching, scope: Scope, c: i64) -> MutualAttention {
    let cfg = AttentionConfig {
        matching,
        scope,
        reduction: 2,
        sinkhorn_iters: 10,
        sinkhorn_eps: 0.1,
        disparity_band: 0.0,
        side_cells: 0,
        occlusion_bin: false,
        zero_start: true,
        disparity: false,
    };
    MutualAttention::new(vs.root() / "att", c, cfg)
}

/// Gives the output projection non-zero weights so changes become visible.
fn randomise_out(vs: &nn::VarStore) {
    tch::no_grad(|| {
        for (name, mut t) in vs.variables() {
            if name.contains("out") {
                t.copy_(&(Tensor::randn_like(&t) * 0.5));
            }
        }
    });
}

#[test]
fn fresh_block_is_identity() {
    for matching in [Matching::Eg, Matching::Ot] {
        for scope in [Scope::Mea, Scope::Mnl] {
            let vs = nn::VarStore::new(Device::Cpu);
            let b = block(&vs, matching, scope, 8);
            let x = Tensor::randn([4, 8, 3, 5], (Kind::Float, Device::Cpu));
            let y = b.forward_pair(&x);
            assert_eq!((y - &x).abs().max().double_value(&[]), 0.0, "{matching:?} {scope:?}");
        }
    }
}

#[test]
fn mea_is_row_local_and_mnl_is_global() {
    tch::manual_seed(11);
    for matching in [Matching::Eg, Matching::Ot] {
        for (scope, local) in [(Scope::Mea, true), (Scope::Mnl, false)] {
            tch::manual_seed(11);
            let vs = nn::VarStore::new(Device::Cpu);
            let b = block(&vs, matching, scope, 8);
            randomise_out(&vs);
            let x = Tensor::randn([2, 8, 4, 6], (Kind::Float, Device::Cpu));
            // Change row 2 of the right view's features (batch index 1).
            let x2 = x.copy();
            let _ = x2.get(1).narrow(1, 2, 1).g_add_scalar_(3.0);
            let diff = (b.forward_pair(&x) - b.forward_pair(&x2)).abs();
            // The left branch (index 0) receives Y^{r→l}: per-row change.
            let per_row = diff.get(0).sum_dim_intlist(&[0, 2][..], false, Kind::Float);
            let rows: Vec<f64> = (0..4).map(|r| per_row.double_value(&[r])).collect();
            let others = rows[0] + rows[1] + rows[3];
            if local {
                assert!(rows[2] > 1e-4, "{matching:?} MEA: row 2 unchanged {rows:?}");
                assert_eq!(others, 0.0, "{matching:?} MEA leaked to other rows: {rows:?}");
            } else {
                assert!(others > 1e-4, "{matching:?} MNL should change other rows: {rows:?}");
            }
        }
    }
}

#[test]
fn band_gives_no_weight_outside_it_in_both_directions() {
    tch::manual_seed(9);
    for matching in [Matching::Eg, Matching::Ot] {
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = AttentionConfig {
            matching,
            scope: Scope::Mea,
            reduction: 2,
            sinkhorn_iters: 10,
            sinkhorn_eps: 0.1,
            disparity_band: 0.3,
            side_cells: 0,
            occlusion_bin: false,
            zero_start: true,
            disparity: false,
        };
        let b = MutualAttention::new(vs.root() / "att", 8, cfg);
        let x = Tensor::randn([2, 8, 3, 10], (Kind::Float, Device::Cpu)); // one pair, rows of 10
        let (_, m) = b.forward_pair_with_matching(&x); // [2·3, 10, 10]
        let d_max = 3; // ceil(0.3 · 10)
        let (mut inside, mut outside) = (0.0, 0.0);
        for g in 0..6 {
            for j in 0..10i64 {
                for k in 0..10i64 {
                    // Groups 0..3 are l→r (j left, k right: d = j − k), 3..6 are r→l (d = k − j).
                    let d = if g < 3 { j - k } else { k - j };
                    let v = m.double_value(&[g, j, k]);
                    if (0..=d_max).contains(&d) {
                        inside += v
                    } else {
                        outside += v.abs()
                    }
                }
            }
        }
        assert_eq!(outside, 0.0, "{matching:?}: weight outside the band");
        assert!(inside > 1.0, "{matching:?}: no weight inside the band");
    }
}

#[test]
fn the_pair_path_reuses_one_projection_for_both_directions_exactly() {
    // forward_pair projects x once and swaps the halves for view 2; projecting each view on
    // its own must give the same plan, and the update must be x + swap(W(Y)).
    tch::manual_seed(12);
    for matching in [Matching::Eg, Matching::Ot] {
        let vs = nn::VarStore::new(Device::Cpu);
        let b = block(&vs, matching, Scope::Mea, 8);
        randomise_out(&vs);
        let x = Tensor::randn([4, 8, 3, 6], (Kind::Float, Device::Cpu));
        let (y, m) = b.forward_pair_with_matching(&x);
        let separate = b.matching(&x, &swap_views(&x), None);
        assert!((&m - &separate).abs().max().double_value(&[]) < 1e-6, "{matching:?}: plans differ");
        // Eq. 1 written out per row: Y[n, c, h, k] = Σ_j M[n, h, j, k] Ψ(X)[n, c, h, j] (OT's plan
        // scaled by the row length), then each image gets its partner's W(Y).
        let (n, _, h, w) = x.size4().unwrap();
        let scale = if matching == Matching::Ot { w as f64 } else { 1.0 };
        let plan = separate.view([n, h, w, w]) * scale;
        let eq1 = Tensor::einsum("nhjk,nchj->nchk", &[&plan, &b.value.forward(&x)], None::<i64>);
        let expected = &x + swap_views(&b.out.forward(&eq1));
        assert!((&y - &expected).abs().max().double_value(&[]) < 1e-5, "{matching:?}: y is not x + swap(W(Y))");
        assert!((&y - &x).abs().max().double_value(&[]) > 1e-3, "{matching:?}: the block changed nothing");
    }
}

#[test]
fn eg_weights_are_not_saturated_at_init() {
    // Encoder level 4: 512 channels, 256-d embeddings with C₂ = C₁; rows of 20 positions.
    tch::manual_seed(4);
    let vs = nn::VarStore::new(Device::Cpu);
    let b = block(&vs, Matching::Eg, Scope::Mea, 512);
    let x1 = Tensor::randn([1, 512, 4, 20], (Kind::Float, Device::Cpu)).relu();
    let x2 = Tensor::randn([1, 512, 4, 20], (Kind::Float, Device::Cpu)).relu();
    let peak = b.matching(&x1, &x2, None).max().double_value(&[]);
    assert!(peak < 0.5, "a column puts {peak} of its weight on one position");
}

#[test]
fn eg_columns_are_distributions_and_ot_columns_carry_mass() {
    tch::manual_seed(5);
    let x1 = Tensor::randn([1, 8, 2, 5], (Kind::Float, Device::Cpu));
    let x2 = Tensor::randn([1, 8, 2, 5], (Kind::Float, Device::Cpu));
    let vs = nn::VarStore::new(Device::Cpu);
    let m = block(&vs, Matching::Eg, Scope::Mea, 8).matching(&x1, &x2, None);
    assert_eq!(m.size(), vec![2, 5, 5]);
    let cols = m.sum_dim_intlist(1i64, false, Kind::Float);
    assert!((cols - 1.0).abs().max().double_value(&[]) < 1e-5);
    let vs = nn::VarStore::new(Device::Cpu);
    let ot = block(&vs, Matching::Ot, Scope::Mea, 8);
    let plan = ot.matching(&x1, &x2, None);
    let total = plan.sum_dim_intlist(&[1, 2][..], false, Kind::Float);
    assert!((total - 1.0).abs().max().double_value(&[]) < 1e-4, "each row's plan carries unit mass");
}
