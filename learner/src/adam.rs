//! Adam on plain tensors, so that its moments and step count go into checkpoints (tch's
//! optimisers cannot save their state). Kingma & Ba (2015), Algorithm 1.
//!
//! Why flat buffers: at this project's network sizes the update is bound by libtorch's
//! per-call overhead, not by arithmetic. Every parameter of a `VarStore` is re-pointed
//! (`set_data`) into one contiguous buffer, and every gradient into another, so one Adam
//! step is a handful of calls on one tensor instead of a dozen per parameter, zeroing the
//! gradients is one call, and the global gradient norm is one reduction. Parameters keep
//! their names, shapes and `VarStore` entries; only their storage is shared.

use tch::{nn::VarStore, Kind, Tensor};

/// Adam over the variables of one `VarStore`, in name order.
pub struct Adam {
    pub lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    pub step: i64,
    names: Vec<String>,
    params: Vec<Tensor>,
    /// (offset, length) of each parameter in the flat buffers.
    spans: Vec<(i64, i64)>,
    /// Where each parameter's gradient lives when it is a view of `flat_grads`.
    grad_addresses: Vec<usize>,
    flat_params: Tensor,
    flat_grads: Tensor,
    m: Tensor,
    v: Tensor,
}

impl Adam {
    /// `eps` is Adam's ε (`learn.adam_eps`: 1e-5, CleanRL's and the paper code's).
    pub fn new(vs: &VarStore, lr: f64, eps: f64) -> Self {
        let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let (names, mut params): (Vec<String>, Vec<Tensor>) = vars.into_iter().unzip();
        let mut spans = Vec::with_capacity(params.len());
        let mut offset = 0;
        for p in &params {
            let len = p.numel() as i64;
            spans.push((offset, len));
            offset += len;
        }
        let (flat_params, flat_grads) = tch::no_grad(|| {
            let flat = Tensor::cat(
                &params.iter().map(|p| p.reshape([-1])).collect::<Vec<_>>(),
                0,
            );
            for (p, &(off, len)) in params.iter_mut().zip(&spans) {
                p.set_data(&flat.narrow(0, off, len).view(p.size().as_slice()));
            }
            let grads = Tensor::zeros([offset], (Kind::Float, flat.device()));
            (flat, grads)
        });
        // Gradients exist only after a backward pass: run one that gives every parameter
        // a (zero) gradient, then point those into the flat gradient buffer.
        let touch = params
            .iter()
            .map(|p| p.sum(Kind::Float) * 0.0)
            .reduce(|a, b| a + b);
        if let Some(touch) = touch {
            touch.backward();
        }
        let m = flat_params.zeros_like();
        let v = flat_params.zeros_like();
        let mut adam = Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps,
            step: 0,
            names,
            grad_addresses: Vec::new(),
            params,
            spans,
            flat_params,
            flat_grads,
            m,
            v,
        };
        adam.bind_grads();
        adam.zero_grad();
        adam
    }

    /// Makes every parameter's gradient a view of `flat_grads` again where autograd gave
    /// it its own storage. Autograd accumulates in place into an existing gradient, so
    /// after the first pass this only compares addresses (no libtorch op on the hot path).
    fn bind_grads(&mut self) {
        if self.grad_addresses.is_empty() {
            self.grad_addresses = self
                .spans
                .iter()
                .map(|&(off, len)| self.flat_grads.narrow(0, off, len).data_ptr() as usize)
                .collect();
        }
        tch::no_grad(|| {
            for (i, p) in self.params.iter().enumerate() {
                let mut g = p.grad();
                if g.defined() && g.data_ptr() as usize == self.grad_addresses[i] {
                    continue;
                }
                let (off, len) = self.spans[i];
                let mut slot = self
                    .flat_grads
                    .narrow(0, off, len)
                    .view(p.size().as_slice());
                if g.defined() {
                    slot.copy_(&g);
                    g.set_data(&slot);
                } else {
                    let _ = slot.zero_();
                }
            }
        });
    }

    pub fn zero_grad(&mut self) {
        let _ = self.flat_grads.zero_();
    }

    /// All gradients, flat, in name order (call after the backward pass; [`Adam::step`]
    /// uses the same buffer).
    pub fn gradient(&mut self) -> &Tensor {
        self.bind_grads();
        &self.flat_grads
    }

    /// The flat parameters (a view shared with every parameter), for tests.
    pub fn flat_params(&self) -> &Tensor {
        &self.flat_params
    }

    /// Where the parameter `name` lies in the flat buffers: (offset, length).
    pub(crate) fn span(&self, name: &str) -> Option<(usize, usize)> {
        let i = self.names.iter().position(|n| n == name)?;
        let (off, len) = self.spans[i];
        Some((off as usize, len as usize))
    }

    /// The flat parameters as a slice, to read (the fused engine's acting).
    pub(crate) fn host_params(&self) -> &[f32] {
        let t = &self.flat_params;
        assert!(
            t.device() == tch::Device::Cpu && t.kind() == Kind::Float && t.is_contiguous(),
            "the fused engine needs contiguous f32 buffers on the CPU"
        );
        // SAFETY: a contiguous f32 CPU buffer of `numel` elements owned by this Adam;
        // nothing writes it while `self` is borrowed.
        unsafe { std::slice::from_raw_parts(t.data_ptr() as *const f32, t.numel()) }
    }

    /// The flat parameters, to read, and the flat gradients, to write, as slices: what
    /// the fused engine computes on (CPU only). [`Adam::step`] reads the gradients
    /// from the same buffer.
    pub(crate) fn host_slices(&mut self) -> (&[f32], &mut [f32]) {
        // After `new`, every parameter's gradient is a view of `flat_grads`, and a
        // backward pass accumulates into it in place: bind once more in case one ran.
        self.bind_grads();
        for t in [&self.flat_params, &self.flat_grads] {
            assert!(
                t.device() == tch::Device::Cpu && t.kind() == Kind::Float && t.is_contiguous(),
                "the fused engine needs contiguous f32 buffers on the CPU"
            );
        }
        let n = self.flat_params.numel();
        // SAFETY: both tensors are contiguous f32 CPU buffers of `n` elements owned by
        // this Adam (the parameters are views of `flat_params`, read only here), they do
        // not overlap, and the borrows of `self` keep them alive and unaliased by other
        // Rust references for the slices' lifetime.
        unsafe {
            (
                std::slice::from_raw_parts(self.flat_params.data_ptr() as *const f32, n),
                std::slice::from_raw_parts_mut(self.flat_grads.data_ptr() as *mut f32, n),
            )
        }
    }

    /// One update from the parameters' current gradients, scaled by `grad_scale` (the
    /// factor of a global norm clip; 1 for none).
    pub fn step(&mut self, grad_scale: f64) {
        self.bind_grads();
        self.step += 1;
        let bias1 = 1.0 - self.beta1.powi(self.step as i32);
        let bias2 = 1.0 - self.beta2.powi(self.step as i32);
        let step_size = self.lr / bias1;
        tch::no_grad(|| {
            let mut g = self.flat_grads.shallow_clone();
            if grad_scale != 1.0 {
                let _ = g.g_mul_scalar_(grad_scale);
            }
            let _ = self.m.lerp_(&g, 1.0 - self.beta1);
            let _ = self.v.lerp_(&g.square(), 1.0 - self.beta2);
            // p ← p − step·m / (√(v/bias2) + ε), as p + m / d with
            // d = −(√v/√bias2 + ε)/step, in four calls.
            let mut d = self.v.sqrt();
            let _ = d.g_mul_scalar_(-1.0 / (step_size * bias2.sqrt()));
            let _ = d.g_add_scalar_(-self.eps / step_size);
            let _ = self.flat_params.addcdiv_(&self.m, &d);
        });
    }

    /// Named moment tensors, for checkpoints (copies, so each holds only its own values).
    pub fn state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (name, &(off, len)) in self.names.iter().zip(&self.spans) {
            for (kind, flat) in [("m", &self.m), ("v", &self.v)] {
                out.push((
                    format!("{prefix}.{kind}.{name}"),
                    flat.narrow(0, off, len).copy(),
                ));
            }
        }
        out
    }

    /// Restores moments saved by [`Adam::state`]; fails naming a missing tensor.
    pub(crate) fn load_state(
        &mut self,
        prefix: &str,
        tensors: &std::collections::HashMap<String, Tensor>,
    ) -> Result<(), String> {
        tch::no_grad(|| {
            for (name, &(off, len)) in self.names.iter().zip(&self.spans) {
                for (kind, flat) in [("m", &self.m), ("v", &self.v)] {
                    let key = format!("{prefix}.{kind}.{name}");
                    let t = tensors
                        .get(&key)
                        .ok_or_else(|| format!("checkpoint lacks {key}"))?;
                    if t.numel() as i64 != len {
                        return Err(format!("{key} has {} values, not {len}", t.numel()));
                    }
                    flat.narrow(0, off, len).copy_(&t.reshape([-1]));
                }
            }
            Ok(())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn;

    /// The flat step against Algorithm 1 written out per parameter, over a few steps
    /// with different gradients and a clip factor.
    #[test]
    fn flat_adam_matches_the_per_parameter_algorithm() {
        let vs = VarStore::new(tch::Device::Cpu);
        let root = vs.root();
        let w = root.var("w", &[3, 2], nn::Init::Uniform { lo: -1.0, up: 1.0 });
        let b = root.var("b", &[2], nn::Init::Const(0.5));
        let mut reference: Vec<Tensor> = [&b, &w].iter().map(|t| t.detach().copy()).collect();
        let mut m: Vec<Tensor> = reference.iter().map(|t| t.zeros_like()).collect();
        let mut v: Vec<Tensor> = reference.iter().map(|t| t.zeros_like()).collect();
        let mut adam = Adam::new(&vs, 0.01, 1e-5);
        let x = Tensor::from_slice(&[0.3f32, -0.7, 1.1]).view([1, 3]);
        for step in 1..=5 {
            adam.zero_grad();
            let loss = (x.matmul(&w) + &b).square().sum(Kind::Float) * step as f64;
            loss.backward();
            let scale = if step == 3 { 0.5 } else { 1.0 };
            let grads: Vec<Tensor> = [&b, &w].iter().map(|t| t.grad() * scale).collect();
            adam.step(scale);
            let (b1, b2) = (0.9f64, 0.999f64);
            for k in 0..2 {
                m[k] = &m[k] * b1 + &grads[k] * (1.0 - b1);
                v[k] = &v[k] * b2 + grads[k].square() * (1.0 - b2);
                let mhat = &m[k] / (1.0 - b1.powi(step));
                let vhat = &v[k] / (1.0 - b2.powi(step));
                reference[k] = &reference[k] - mhat / (vhat.sqrt() + 1e-5) * 0.01;
            }
            for (k, p) in [&b, &w].iter().enumerate() {
                let diff = (p.detach() - &reference[k]).abs().max().double_value(&[]);
                assert!(diff < 1e-6, "step {step}, parameter {k}: off by {diff}");
            }
        }
        // Parameters are views of the flat buffer, gradients of the flat gradient.
        assert_eq!(w.data_ptr(), adam.flat_params().narrow(0, 2, 6).data_ptr());
        assert_eq!(adam.gradient().size(), vec![8]);
    }
}
