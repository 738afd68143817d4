//! One network's trunk of the recurrent fused engine: the input LayerNorm, the MLP body
//! (linear, activation, LayerNorm), the GRU over step-major sequences and its
//! LayerNorm, forward and backward through time, over flat f32 buffers.

use protocol::config::LearnConfig;

use crate::adam::Adam;
use crate::fused::{fast_tanh, Dense};

/// PyTorch's LayerNorm ε (`nn::layer_norm`'s default).
const LAYER_NORM_EPS: f64 = 1e-5;

/// A LayerNorm's place in its network's flat buffer: gain `[dim]` at `w`, shift at `b`.
#[derive(Debug, Clone, Copy)]
struct Norm {
    w: usize,
    b: usize,
    dim: usize,
}

/// What a LayerNorm's forward pass keeps for its backward pass.
#[derive(Default)]
struct NormCache {
    x_hat: Vec<f32>,
    rstd: Vec<f32>,
}

impl Norm {
    fn find(adam: &Adam, prefix: &str) -> Result<Self, String> {
        let span = |part: &str| {
            adam.span(&format!("{prefix}.{part}"))
                .ok_or_else(|| format!("the network has no {prefix}.{part}"))
        };
        let ((w, dim), (b, _)) = (span("weight")?, span("bias")?);
        Ok(Self { w, b, dim })
    }

    /// `y = γ·(x − μ)/√(σ² + ε) + β` per row (σ² the biased variance).
    fn forward(&self, p: &[f32], x: &[f32], rows: usize, y: &mut Vec<f32>, c: &mut NormCache) {
        let d = self.dim;
        let (gain, shift) = (&p[self.w..self.w + d], &p[self.b..self.b + d]);
        y.resize(rows * d, 0.0);
        c.x_hat.resize(rows * d, 0.0);
        c.rstd.resize(rows, 0.0);
        for (r, ((xr, yr), hr)) in x[..rows * d]
            .chunks_exact(d)
            .zip(y[..rows * d].chunks_exact_mut(d))
            .zip(c.x_hat[..rows * d].chunks_exact_mut(d))
            .enumerate()
        {
            let mean = lane_sum(xr, |v| v) / d as f32;
            let var = lane_sum(xr, |v| (v - mean) * (v - mean)) / d as f32;
            let rstd = 1.0 / (var + LAYER_NORM_EPS as f32).sqrt();
            c.rstd[r] = rstd;
            for ((((y, h), &x), &g), &b) in yr
                .iter_mut()
                .zip(hr.iter_mut())
                .zip(xr)
                .zip(gain)
                .zip(shift)
            {
                *h = (x - mean) * rstd;
                *y = *h * g + b;
            }
        }
    }

    /// From `dy`: the gain's and shift's gradients into `g`, and `dx` where asked.
    fn backward(
        &self,
        p: &[f32],
        c: &NormCache,
        dy: &[f32],
        rows: usize,
        g: &mut [f32],
        dx: Option<&mut [f32]>,
    ) {
        let d = self.dim;
        let gain = &p[self.w..self.w + d];
        let mut d_gain = vec![0.0f32; d];
        let mut d_shift = vec![0.0f32; d];
        for (dyr, hr) in dy[..rows * d].chunks_exact(d).zip(c.x_hat.chunks_exact(d)) {
            for (((dg, ds), &dy), &h) in d_gain.iter_mut().zip(d_shift.iter_mut()).zip(dyr).zip(hr)
            {
                *dg += dy * h;
                *ds += dy;
            }
        }
        g[self.w..self.w + d].copy_from_slice(&d_gain);
        g[self.b..self.b + d].copy_from_slice(&d_shift);
        let Some(dx) = dx else { return };
        let inv_d = 1.0 / d as f32;
        for (((dyr, hr), dxr), &rstd) in dy[..rows * d]
            .chunks_exact(d)
            .zip(c.x_hat.chunks_exact(d))
            .zip(dx[..rows * d].chunks_exact_mut(d))
            .zip(&c.rstd)
        {
            let (mut m1, mut m2) = ([0.0f32; LANES], [0.0f32; LANES]);
            for (k, ((&dy, &g), &h)) in dyr.iter().zip(gain).zip(hr).enumerate() {
                m1[k % LANES] += dy * g;
                m2[k % LANES] += dy * g * h;
            }
            let (m1, m2) = (
                m1.iter().sum::<f32>() * inv_d,
                m2.iter().sum::<f32>() * inv_d,
            );
            for (((dx, &dy), &g), &h) in dxr.iter_mut().zip(dyr).zip(gain).zip(hr) {
                *dx = rstd * (dy * g - m1 - h * m2);
            }
        }
    }
}

/// Accumulators of a sum kept apart so that the compiler may vectorise it (a float sum
/// in one accumulator must be added in order).
const LANES: usize = 8;

/// Σ f(x) over `xs`, in [`LANES`] interleaved partial sums.
#[inline]
fn lane_sum(xs: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut acc = [0.0f32; LANES];
    let chunks = xs.chunks_exact(LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for (a, &x) in acc.iter_mut().zip(c) {
            *a += f(x);
        }
    }
    acc.iter().sum::<f32>() + tail.iter().map(|&x| f(x)).sum::<f32>()
}

/// σ(x) as ½·tanh(x/2) + ½, by [`fast_tanh`] (vectorised, unlike `expf`).
#[inline]
fn sigmoid(x: f32) -> f32 {
    0.5 * fast_tanh(0.5 * x) + 0.5
}

/// One hidden layer of the body: linear, activation, optional LayerNorm.
struct Hidden {
    dense: Dense,
    norm: Option<Norm>,
}

/// One network's trunk as [`crate::nets`] builds it for a recurrent learner: optional
/// input LayerNorm, the hidden layers, the GRU and its optional LayerNorm.
pub(super) struct Trunk {
    input_norm: Option<Norm>,
    hidden: Vec<Hidden>,
    gru_ih: Dense,
    gru_hh: Dense,
    gru_norm: Option<Norm>,
    /// The GRU's state width H.
    pub(super) width: usize,
}

/// A trunk's buffers for one minibatch (kept between minibatches).
#[derive(Default)]
pub(super) struct TrunkScratch {
    /// `outs[0]` the input (after its LayerNorm), `outs[k + 1]` layer k's output (after
    /// its LayerNorm; its activation's output without one).
    outs: Vec<Vec<f32>>,
    /// Each hidden layer's activation output, where a LayerNorm follows it.
    acts: Vec<Vec<f32>>,
    norms: Vec<NormCache>,
    input_norm: NormCache,
    /// `[R, 3H]`: the input side of every step; `[R, 3H]` the hidden side.
    gi: Vec<f32>,
    gh: Vec<f32>,
    /// `[R, H]` each: the state a step started from (after its reset), the gates r, z,
    /// the candidate n and the state after the step.
    hp: Vec<f32>,
    r: Vec<f32>,
    z: Vec<f32>,
    n: Vec<f32>,
    pub(super) h: Vec<f32>,
    /// `[R, H]`: the trunk's features (the states after the GRU's LayerNorm).
    pub(super) features: Vec<f32>,
    gru_norm: NormCache,
    /// Backward buffers.
    pub(super) d_features: Vec<f32>,
    d_h: Vec<f32>,
    d_gi: Vec<f32>,
    d_gh: Vec<f32>,
    d_carry: Vec<f32>,
    d_hp: Vec<f32>,
    d_a: Vec<f32>,
    d_b: Vec<f32>,
}

impl Trunk {
    pub(super) fn find(adam: &Adam, prefix: &str, cfg: &LearnConfig) -> Result<Self, String> {
        let hidden: Vec<Hidden> = (0..cfg.layers)
            .map(|k| {
                Ok(Hidden {
                    dense: Dense::find(adam, &format!("{prefix}.fc{k}"))?,
                    norm: match cfg.hidden_layer_norm {
                        true => Some(Norm::find(adam, &format!("{prefix}.norm{k}"))?),
                        false => None,
                    },
                })
            })
            .collect::<Result<_, String>>()?;
        let gru = |part: &str| {
            Dense::at(
                adam,
                &format!("{prefix}.gru.w_{part}"),
                &format!("{prefix}.gru.b_{part}"),
            )
        };
        let (gru_ih, gru_hh) = (gru("ih")?, gru("hh")?);
        Ok(Self {
            input_norm: match cfg.input_layer_norm {
                true => Some(Norm::find(adam, &format!("{prefix}.input_norm"))?),
                false => None,
            },
            hidden,
            width: gru_hh.inp,
            gru_ih,
            gru_hh,
            gru_norm: match cfg.hidden_layer_norm {
                true => Some(Norm::find(adam, &format!("{prefix}.gru_norm"))?),
                false => None,
            },
        })
    }

    /// The features `[R, H]` (into `s.features`) of the step-major rows `x` `[R, d]`
    /// (R = L·u: u sequences of L steps, step l of sequence j at row l·u + j), each
    /// sequence replayed from its state `h0` `[u, H]`, reset where `keep` `[R]` is 0
    /// (read from the second step on, as `Gru::sequences` does).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn forward(
        &self,
        p: &[f32],
        x: &[f32],
        u: usize,
        h0: &[f32],
        keep: &[f32],
        relu: bool,
        s: &mut TrunkScratch,
    ) {
        let rows = keep.len();
        self.body_forward(p, x, rows, relu, s);
        self.gru_forward(p, u, h0, keep, s);
    }

    /// The body's output (`s.outs[layers]`) of the rows `x`.
    fn body_forward(&self, p: &[f32], x: &[f32], rows: usize, relu: bool, s: &mut TrunkScratch) {
        let n_layers = self.hidden.len();
        s.outs.resize_with(n_layers + 1, Vec::new);
        s.acts.resize_with(n_layers, Vec::new);
        s.norms.resize_with(n_layers, NormCache::default);
        match &self.input_norm {
            Some(norm) => norm.forward(p, x, rows, &mut s.outs[0], &mut s.input_norm),
            None => {
                s.outs[0].clear();
                s.outs[0].extend_from_slice(x);
            }
        }
        for (k, layer) in self.hidden.iter().enumerate() {
            let (done, rest) = s.outs.split_at_mut(k + 1);
            let input = &done[k];
            let out = &mut rest[0];
            let y = match layer.norm {
                Some(_) => &mut s.acts[k],
                None => &mut *out,
            };
            y.resize(rows * layer.dense.out, 0.0);
            layer.dense.forward(p, input, rows, y);
            if relu {
                y.iter_mut().for_each(|v| *v = v.max(0.0));
            } else {
                y.iter_mut().for_each(|v| *v = fast_tanh(*v));
            }
            if let Some(norm) = &layer.norm {
                norm.forward(p, &s.acts[k], rows, out, &mut s.norms[k]);
            }
        }
    }

    /// The GRU over the body's output and its LayerNorm: the states (`s.h`) and the
    /// features.
    fn gru_forward(&self, p: &[f32], u: usize, h0: &[f32], keep: &[f32], s: &mut TrunkScratch) {
        let rows = keep.len();
        let h = self.width;
        let body = &s.outs[self.hidden.len()];
        s.gi.resize(rows * 3 * h, 0.0);
        self.gru_ih.forward(p, body, rows, &mut s.gi);
        for v in [&mut s.hp, &mut s.r, &mut s.z, &mut s.n, &mut s.h] {
            v.resize(rows * h, 0.0);
        }
        s.gh.resize(rows * 3 * h, 0.0);
        let steps = rows / u;
        for t in 0..steps {
            let span = t * u * h..(t + 1) * u * h;
            if t == 0 {
                s.hp[span.clone()].copy_from_slice(&h0[..u * h]);
            } else {
                let prev = &s.h[(t - 1) * u * h..t * u * h];
                for ((hp, prev), &keep) in s.hp[span.clone()]
                    .chunks_exact_mut(h)
                    .zip(prev.chunks_exact(h))
                    .zip(&keep[t * u..(t + 1) * u])
                {
                    hp.iter_mut().zip(prev).for_each(|(hp, &v)| *hp = v * keep);
                }
            }
            self.gru_hh.forward(
                p,
                &s.hp[span.clone()],
                u,
                &mut s.gh[t * u * 3 * h..(t + 1) * u * 3 * h],
            );
            let span = t * u * h..(t + 1) * u * h;
            let gates = t * u * 3 * h..(t + 1) * u * 3 * h;
            for (((((gi, gh), hp), r), z), (n, h_out)) in s.gi[gates.clone()]
                .chunks_exact(3 * h)
                .zip(s.gh[gates].chunks_exact(3 * h))
                .zip(s.hp[span.clone()].chunks_exact(h))
                .zip(s.r[span.clone()].chunks_exact_mut(h))
                .zip(s.z[span.clone()].chunks_exact_mut(h))
                .zip(
                    s.n[span.clone()]
                        .chunks_exact_mut(h)
                        .zip(s.h[span].chunks_exact_mut(h)),
                )
            {
                let (gi_r, gi) = gi.split_at(h);
                let (gi_z, gi_n) = gi.split_at(h);
                let (gh_r, gh) = gh.split_at(h);
                let (gh_z, gh_n) = gh.split_at(h);
                for (r, (&a, &b)) in r.iter_mut().zip(gi_r.iter().zip(gh_r)) {
                    *r = sigmoid(a + b);
                }
                for (z, (&a, &b)) in z.iter_mut().zip(gi_z.iter().zip(gh_z)) {
                    *z = sigmoid(a + b);
                }
                for ((n, &r), (&a, &b)) in n.iter_mut().zip(r.iter()).zip(gi_n.iter().zip(gh_n)) {
                    *n = fast_tanh(a + r * b);
                }
                for (((h_out, &n), &z), &hp) in h_out.iter_mut().zip(n.iter()).zip(z.iter()).zip(hp)
                {
                    *h_out = n + z * (hp - n);
                }
            }
        }
        match &self.gru_norm {
            Some(norm) => norm.forward(p, &s.h, rows, &mut s.features, &mut s.gru_norm),
            None => {
                s.features.clear();
                s.features.extend_from_slice(&s.h);
            }
        }
    }

    /// Every parameter's gradient into `g` (zeroed first) from the gradient with respect
    /// to the features, `s.d_features`, through time.
    pub(super) fn backward(
        &self,
        p: &[f32],
        u: usize,
        keep: &[f32],
        relu: bool,
        s: &mut TrunkScratch,
        g: &mut [f32],
    ) {
        self.gru_backward(p, u, keep, s, g);
        self.body_backward(p, keep.len(), relu, s, g);
    }

    /// Through the GRU's LayerNorm and the GRU through time: the GRU's gradients into
    /// `g`, and the gradient with respect to the body's output into `s.d_a`.
    fn gru_backward(&self, p: &[f32], u: usize, keep: &[f32], s: &mut TrunkScratch, g: &mut [f32]) {
        let rows = keep.len();
        let h = self.width;
        let steps = rows / u;
        // Through the GRU's LayerNorm: the gradient with respect to each step's state.
        s.d_h.resize(rows * h, 0.0);
        match &self.gru_norm {
            Some(norm) => norm.backward(p, &s.gru_norm, &s.d_features, rows, g, Some(&mut s.d_h)),
            None => s.d_h.copy_from_slice(&s.d_features[..rows * h]),
        }
        // Through time: h' = n + z·(h − n), n = tanh(i_n + r·h_n), r, z = σ(i + h).
        s.d_gi.resize(rows * 3 * h, 0.0);
        s.d_gh.resize(rows * 3 * h, 0.0);
        s.d_carry.clear();
        s.d_carry.resize(u * h, 0.0);
        s.d_hp.resize(u * h, 0.0);
        for t in (0..steps).rev() {
            step_backward(s, t, u, h);
            if t == 0 {
                break; // the start states are stored, not learned
            }
            let gates = &s.d_gh[t * u * 3 * h..(t + 1) * u * 3 * h];
            self.gru_hh.input_grad(p, gates, u, &mut s.d_hp, true);
            for ((carry, d_hp), &keep) in s
                .d_carry
                .chunks_exact_mut(h)
                .zip(s.d_hp.chunks_exact(h))
                .zip(&keep[t * u..(t + 1) * u])
            {
                carry.iter_mut().zip(d_hp).for_each(|(c, &d)| *c = d * keep);
            }
        }
        self.gru_hh.backward(p, &s.hp, &s.d_gh, rows, g, None);
        let n_layers = self.hidden.len();
        let width = self
            .hidden
            .iter()
            .map(|l| l.dense.inp.max(l.dense.out))
            .chain([self.gru_ih.inp])
            .max()
            .unwrap_or(0);
        s.d_a.resize(rows * width, 0.0);
        s.d_b.resize(rows * width, 0.0);
        let body_needs_dx = n_layers > 0 || self.input_norm.is_some();
        self.gru_ih.backward(
            p,
            &s.outs[n_layers],
            &s.d_gi,
            rows,
            g,
            body_needs_dx.then_some(&mut s.d_a[..]),
        );
    }

    /// Through the body, from the gradient with respect to its output in `s.d_a`.
    fn body_backward(
        &self,
        p: &[f32],
        rows: usize,
        relu: bool,
        s: &mut TrunkScratch,
        g: &mut [f32],
    ) {
        let n_layers = self.hidden.len();
        // s.d_a: the gradient with respect to outs[k + 1], going down.
        for k in (0..n_layers).rev() {
            let layer = &self.hidden[k];
            let out = layer.dense.out;
            if let Some(norm) = &layer.norm {
                norm.backward(
                    p,
                    &s.norms[k],
                    &s.d_a[..rows * out],
                    rows,
                    g,
                    Some(&mut s.d_b[..rows * out]),
                );
                std::mem::swap(&mut s.d_a, &mut s.d_b);
            }
            // Through the activation, from its output.
            let y = match layer.norm {
                Some(_) => &s.acts[k],
                None => &s.outs[k + 1],
            };
            let dy = &mut s.d_a[..rows * out];
            if relu {
                // A select, not a branch per element (it vectorises).
                dy.iter_mut()
                    .zip(y)
                    .for_each(|(d, &y)| *d = if y > 0.0 { *d } else { 0.0 });
            } else {
                dy.iter_mut().zip(y).for_each(|(d, &y)| *d *= 1.0 - y * y);
            }
            let needs_dx = k > 0 || self.input_norm.is_some();
            layer.dense.backward(
                p,
                &s.outs[k],
                &s.d_a[..rows * out],
                rows,
                g,
                needs_dx.then_some(&mut s.d_b[..]),
            );
            std::mem::swap(&mut s.d_a, &mut s.d_b);
        }
        if let Some(norm) = &self.input_norm {
            norm.backward(p, &s.input_norm, &s.d_a, rows, g, None);
        }
    }
}

/// One step of the GRU's backward pass, for its u rows: the gates' gradients (into
/// `s.d_gi`, `s.d_gh`) and the gradient with respect to the state it started from (into
/// `s.d_hp`), from the gradient carried from the step after it and the step's own.
fn step_backward(s: &mut TrunkScratch, t: usize, u: usize, h: usize) {
    let span = t * u * h..(t + 1) * u * h;
    let gates = t * u * 3 * h..(t + 1) * u * 3 * h;
    for ((((((carry, d_h), d_hp), (r, z)), (n, hp)), gh), (d_gi, d_gh)) in s
        .d_carry
        .chunks_exact(h)
        .zip(s.d_h[span.clone()].chunks_exact(h))
        .zip(s.d_hp.chunks_exact_mut(h))
        .zip(
            s.r[span.clone()]
                .chunks_exact(h)
                .zip(s.z[span.clone()].chunks_exact(h)),
        )
        .zip(
            s.n[span.clone()]
                .chunks_exact(h)
                .zip(s.hp[span].chunks_exact(h)),
        )
        .zip(s.gh[gates.clone()].chunks_exact(3 * h))
        .zip(
            s.d_gi[gates.clone()]
                .chunks_exact_mut(3 * h)
                .zip(s.d_gh[gates].chunks_exact_mut(3 * h)),
        )
    {
        // Every slice cut to h, so that the loop below runs without bounds checks.
        let gh_n = &gh[2 * h..3 * h];
        let (gi_r, rest) = d_gi.split_at_mut(h);
        let (gi_z, gi_n) = rest.split_at_mut(h);
        let (gh_r, rest) = d_gh.split_at_mut(h);
        let (gh_z, gh_nd) = rest.split_at_mut(h);
        let (gi_z, gi_n, gh_z, gh_nd) = (
            &mut gi_z[..h],
            &mut gi_n[..h],
            &mut gh_z[..h],
            &mut gh_nd[..h],
        );
        let (carry, d_h, d_hp) = (&carry[..h], &d_h[..h], &mut d_hp[..h]);
        let (r, z, n, hp) = (&r[..h], &z[..h], &n[..h], &hp[..h]);
        for c in 0..h {
            let dh = carry[c] + d_h[c];
            let (r, z, n) = (r[c], z[c], n[c]);
            let da_n = dh * (1.0 - z) * (1.0 - n * n);
            let da_z = dh * (hp[c] - n) * z * (1.0 - z);
            let da_r = da_n * gh_n[c] * r * (1.0 - r);
            gi_r[c] = da_r;
            gi_z[c] = da_z;
            gi_n[c] = da_n;
            gh_r[c] = da_r;
            gh_z[c] = da_z;
            gh_nd[c] = da_n * r;
            d_hp[c] = dh * z;
        }
    }
}
