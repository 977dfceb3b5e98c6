//! Adam (Kingma & Ba 2015) over a VarStore's trainable variables, with its moments kept here so
//! they can be saved and restored exactly on resume (tch's optimiser does not expose them).
use anyhow::{bail, Context, Result};
use std::path::Path;
use tch::{nn, Kind, Tensor};

pub struct Adam {
    /// (name, variable) of every trainable variable, sorted by name.
    params: Vec<(String, Tensor)>,
    /// Each variable's learning rate as a multiple of `lr` (1 unless [`Adam::scale_lr`] set it).
    lr_scale: Vec<f64>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    pub step: i64,
    pub lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
}

impl Adam {
    pub fn new(vs: &nn::VarStore, lr: f64) -> Self {
        let mut params: Vec<(String, Tensor)> = vs.variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let m = params.iter().map(|(_, t)| Tensor::zeros_like(t)).collect();
        let v = params.iter().map(|(_, t)| Tensor::zeros_like(t)).collect();
        let lr_scale = vec![1.0; params.len()];
        Adam { params, lr_scale, m, v, step: 0, lr, beta1: 0.9, beta2: 0.999, eps: 1e-8 }
    }

    /// Variables whose names start with one of `prefixes` train at `scale` × the learning rate;
    /// returns how many there are.
    pub fn scale_lr(&mut self, prefixes: &[&str], scale: f64) -> usize {
        let mut n = 0;
        for ((name, _), s) in self.params.iter().zip(&mut self.lr_scale) {
            if prefixes.iter().any(|p| name.starts_with(p)) {
                *s = scale;
                n += 1;
            }
        }
        n
    }

    /// The gradient of `loss` with respect to every variable, in the optimiser's order (undefined
    /// for a variable the loss does not reach). The variables' `.grad` is not used: nothing is
    /// zero-filled and accumulated into, each gradient is the buffer autograd made.
    pub fn gradients(&self, loss: &Tensor) -> Vec<Tensor> {
        let vars: Vec<&Tensor> = self.params.iter().map(|(_, p)| p).collect();
        Tensor::run_backward(&[loss], &vars, false, false)
    }

    /// One update with bias-corrected moments from `grads` (one per variable, in the order of
    /// [`Adam::gradients`]); variables without a gradient are left alone.
    /// A non-finite gradient anywhere is an error naming the variable, and nothing is updated
    /// (one NaN would otherwise spread through the moments into every weight).
    pub fn step(&mut self, grads: &[Tensor]) -> Result<()> {
        assert_eq!(grads.len(), self.params.len(), "one gradient per variable");
        // One sum over every gradient is non-finite exactly when some entry is (NaN and ±inf
        // propagate); only then are the variables checked one by one, to name them.
        let sums: Vec<Tensor> =
            tch::no_grad(|| grads.iter().filter(|g| g.defined()).map(|g| g.sum(Kind::Double)).collect());
        let total = if sums.is_empty() {
            0.0
        } else {
            tch::no_grad(|| Tensor::stack(&sums, 0).sum(Kind::Double).double_value(&[]))
        };
        let bad: Vec<&str> = if total.is_finite() {
            vec![]
        } else {
            self.params
                .iter()
                .zip(grads)
                .filter(|(_, g)| g.defined() && tch::no_grad(|| g.isfinite().all().int64_value(&[]) == 0))
                .map(|((name, _), _)| name.as_str())
                .collect()
        };
        if let Some(first) = bad.first() {
            bail!("non-finite gradient in `{first}` and {} more of {} variables", bad.len() - 1, self.params.len());
        }
        self.step += 1;
        let t = self.step as i32;
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2 = 1.0 - self.beta2.powi(t);
        tch::no_grad(|| {
            let moments = self.m.iter_mut().zip(self.v.iter_mut());
            for ((((_, p), g), (m, v)), scale) in self.params.iter_mut().zip(grads).zip(moments).zip(&self.lr_scale) {
                if !g.defined() {
                    continue;
                }
                // In place, with two temporaries per variable (g² and the step): the naive
                // expression allocated eight and took 0.4 s of a 4.9 s hnet-plan step.
                let _ = m.lerp_(g, 1.0 - self.beta1);
                let _ = v.lerp_(&g.square(), 1.0 - self.beta2);
                let mut step = v.sqrt();
                let _ = step.g_mul_scalar_(1.0 / bc2.sqrt()).g_add_scalar_(self.eps).reciprocal_();
                let _ = step.g_mul_(&*m).g_mul_scalar_(-self.lr * scale / bc1);
                let _ = p.g_add_(&step);
            }
        });
        Ok(())
    }

    /// Writes the moments and the step count as safetensors (`m.<name>`, `v.<name>`, `step`).
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut named: Vec<(String, Tensor)> = Vec::with_capacity(2 * self.params.len() + 1);
        for ((name, _), (m, v)) in self.params.iter().zip(self.m.iter().zip(&self.v)) {
            named.push((format!("m.{name}"), m.shallow_clone()));
            named.push((format!("v.{name}"), v.shallow_clone()));
        }
        named.push(("step".into(), Tensor::from(self.step)));
        Tensor::write_safetensors(&named, path)
            .with_context(|| format!("cannot write optimizer state {}", path.display()))
    }

    /// Restores what [`Adam::save`] wrote; every variable's moments must be present.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let file: std::collections::HashMap<String, Tensor> = Tensor::read_safetensors(path)
            .with_context(|| format!("cannot read optimizer state {}", path.display()))?
            .into_iter()
            .collect();
        let step = file.get("step").with_context(|| format!("{}: no `step` entry", path.display()))?;
        for ((name, p), (m, v)) in self.params.iter().zip(self.m.iter_mut().zip(self.v.iter_mut())) {
            for (prefix, dst) in [("m", &mut *m), ("v", &mut *v)] {
                let key = format!("{prefix}.{name}");
                let src = file.get(&key).with_context(|| format!("{}: missing `{key}`", path.display()))?;
                if src.size() != p.size() {
                    bail!("{}: `{key}` has shape {:?}, expected {:?}", path.display(), src.size(), p.size());
                }
                tch::no_grad(|| dst.copy_(&src.to_kind(Kind::Float).to_device(p.device())));
            }
        }
        self.step = step.int64_value(&[]);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn a_scaled_variable_moves_scale_times_as_far() {
        // Adam's first step moves every entry by lr (the bias-corrected m/√v is ±1).
        let vs = nn::VarStore::new(Device::Cpu);
        let a = (vs.root() / "edge").zeros("w", &[3]);
        let b = (vs.root() / "encoder").zeros("w", &[3]);
        let mut opt = Adam::new(&vs, 0.01);
        assert_eq!(opt.scale_lr(&["edge."], 10.0), 1);
        let loss = (&a + &b).sum(Kind::Float);
        let grads = opt.gradients(&loss);
        opt.step(&grads).unwrap();
        let moved = |t: &Tensor| t.abs().max().double_value(&[]);
        assert!((moved(&a) - 0.1).abs() < 1e-6, "scaled: {}", moved(&a));
        assert!((moved(&b) - 0.01).abs() < 1e-6, "unscaled: {}", moved(&b));
    }

    #[test]
    fn minimises_a_quadratic_and_round_trips() {
        let vs = nn::VarStore::new(Device::Cpu);
        let x = vs.root().var("x", &[3], nn::Init::Const(5.0));
        let mut opt = Adam::new(&vs, 0.1);
        for _ in 0..300 {
            let g = opt.gradients(&(&x * &x).sum(Kind::Float));
            opt.step(&g).unwrap();
        }
        assert!(x.abs().max().double_value(&[]) < 0.05, "{x:?}");
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("opt.safetensors");
        opt.save(&p).unwrap();
        let mut other = Adam::new(&vs, 0.1);
        other.load(&p).unwrap();
        assert_eq!(other.step, 300);
        assert!(other.m[0].equal(&opt.m[0]) && other.v[0].equal(&opt.v[0]));
    }

    #[test]
    fn the_first_steps_move_every_weight_by_the_learning_rate_whatever_its_gradient_scale() {
        // Adam's bias-corrected m / √v is ±1 while a gradient keeps its sign, so weights with
        // gradients 1e-3 and 1e3 both move by lr per step (SGD would move them 1e6 apart).
        let vs = nn::VarStore::new(Device::Cpu);
        let x = vs.root().var("x", &[2], nn::Init::Const(0.0));
        let scale = Tensor::from_slice(&[1e-3f32, 1e3]);
        let mut opt = Adam::new(&vs, 0.01);
        for _ in 0..3 {
            let g = opt.gradients(&(&x * &scale).sum(Kind::Float));
            opt.step(&g).unwrap();
        }
        for i in 0..2 {
            let moved = x.double_value(&[i]);
            assert!((moved + 0.03).abs() < 1e-4, "weight {i} moved {moved}, expected −3 × lr");
        }
    }

    #[test]
    fn two_steps_match_the_update_of_kingma_and_ba_computed_by_hand() {
        // Gradients 0.5 then −2 for w₀ = 1: m₁ = 0.05, v₁ = 2.5e-4 → w₁ = 1 − lr;
        // m₂ = 0.9·0.05 − 0.2 = −0.155, v₂ = 0.999·2.5e-4 + 0.004 = 0.00424975,
        // w₂ = w₁ − lr · (m₂ / 0.19) / (√(v₂ / 0.001999) + 1e-8).
        let vs = nn::VarStore::new(Device::Cpu);
        let w = vs.root().var("w", &[1], nn::Init::Const(1.0));
        let lr = 0.1;
        let mut opt = Adam::new(&vs, lr);
        for g in [0.5, -2.0] {
            let grads = opt.gradients(&(&w * g).sum(Kind::Float));
            opt.step(&grads).unwrap();
        }
        let (m2, v2) = (0.9 * 0.05 - 0.1 * 2.0, 0.999 * 0.25 * 0.001 + 0.001 * 4.0);
        let (bc1, bc2) = (1.0 - 0.9f64 * 0.9, 1.0 - 0.999f64 * 0.999);
        let expected = 1.0 - lr - lr * (m2 / bc1) / ((v2 / bc2).sqrt() + 1e-8);
        let got = w.double_value(&[0]);
        assert!((got - expected).abs() < 1e-6, "w after two steps: {got}, by hand {expected}");
        assert!((opt.m[0].double_value(&[0]) - m2).abs() < 1e-7 && (opt.v[0].double_value(&[0]) - v2).abs() < 1e-9);
    }

    #[test]
    fn a_variable_the_loss_does_not_reach_has_no_gradient_and_stays() {
        // `c` is not in the loss: its gradient is undefined and it must not move, while `w`
        // takes Adam's first step (−lr · sign of its gradient); `.grad` is never filled.
        let vs = nn::VarStore::new(Device::Cpu);
        let w = vs.root().var_copy("w", &Tensor::from_slice(&[0.5f32, -1.0, 2.0]));
        let c = vs.root().var_copy("c", &Tensor::from_slice(&[3.0f32]));
        let mut opt = Adam::new(&vs, 0.1);
        let grads = opt.gradients(&(&w * &w * Tensor::from_slice(&[1.0f32, 2.0, 3.0])).sum(Kind::Float));
        assert_eq!(grads.iter().filter(|g| g.defined()).count(), 1, "only w has a gradient");
        opt.step(&grads).unwrap();
        let moved = Vec::<f32>::try_from(&w).unwrap();
        for (got, start) in moved.iter().zip([0.5f32, -1.0, 2.0]) {
            assert!((got - (start - 0.1 * start.signum())).abs() < 1e-6, "{moved:?}");
        }
        assert_eq!(c.double_value(&[0]), 3.0, "the unused variable moved");
        assert!(!w.grad().defined(), "gradients() leaves .grad alone");
    }

    #[test]
    fn a_non_finite_gradient_names_the_variable_and_changes_nothing() {
        let vs = nn::VarStore::new(Device::Cpu);
        let x = vs.root().var("x", &[2], nn::Init::Const(1.0));
        let mut opt = Adam::new(&vs, 0.1);
        let g = opt.gradients(&(&x * Tensor::from_slice(&[1.0f32, f32::NAN])).sum(Kind::Float));
        let err = opt.step(&g).unwrap_err().to_string();
        assert!(err.contains("`x`"), "{err}");
        assert_eq!(opt.step, 0);
        assert!(
            x.equal(&Tensor::ones([2], (Kind::Float, Device::Cpu)))
                && opt.m[0].abs().sum(Kind::Float).double_value(&[]) == 0.0
        );
    }
}
