//! The optimiser: PyTorch's Adam, implemented here so its moments can be
//! checkpointed (tch cannot save libtorch's).

use tch::Tensor;

use super::Trainer;

/// Adam's state for one variable.
pub(super) struct Moments {
    pub(super) m: Tensor,
    pub(super) v: Tensor,
}

impl Trainer {
    /// PyTorch's Adam: g ← ∇ + λθ; m ← β₁m + (1−β₁)g; v ← β₂v + (1−β₂)g²;
    /// θ ← θ − lr/(1−β₁ᵗ) · m / (√v/√(1−β₂ᵗ) + ε). Variables without a
    /// gradient are left alone.
    pub(super) fn adam_update(&mut self, lr: f64) {
        let o = &self.cfg.optimizer;
        let t = (self.step + 1) as i32;
        let bc1 = 1.0 - o.beta1.powi(t);
        let bc2 = 1.0 - o.beta2.powi(t);
        tch::no_grad(|| {
            for (p, mo) in self.params.values_mut() {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let g = if o.weight_decay != 0.0 { &g + &*p * o.weight_decay } else { g };
                mo.m *= o.beta1;
                mo.m += &g * (1.0 - o.beta1);
                mo.v *= o.beta2;
                mo.v += g.square() * (1.0 - o.beta2);
                let denom = mo.v.sqrt() / bc2.sqrt() + o.eps;
                *p -= (&mo.m / denom) * (lr / bc1);
            }
        });
    }
}
