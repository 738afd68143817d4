//! The fused engines' linear layer over a flat parameter buffer (one `sgemm` for each
//! of its forward product, weight gradient and input gradient) and the vectorisable
//! tanh that both engines' activations and the GRU's gates use.

use crate::adam::Adam;

/// One linear layer's place in its network's flat buffer: `y = x·Wᵀ + b` with `W`
/// `[out, inp]` row-major at `w` and `b` `[out]` at `b`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Dense {
    pub(crate) w: usize,
    pub(crate) b: usize,
    pub(crate) inp: usize,
    pub(crate) out: usize,
}

impl Dense {
    pub(crate) fn find(adam: &Adam, prefix: &str) -> Result<Self, String> {
        Self::at(adam, &format!("{prefix}.weight"), &format!("{prefix}.bias"))
    }

    /// The layer whose weight and bias the parameters `weight` and `bias` are.
    pub(crate) fn at(adam: &Adam, weight: &str, bias: &str) -> Result<Self, String> {
        let span = |name: &str| {
            adam.span(name)
                .ok_or_else(|| format!("the network has no {name}"))
        };
        let ((w, w_len), (b, out)) = (span(weight)?, span(bias)?);
        Ok(Self {
            w,
            b,
            inp: w_len / out,
            out,
        })
    }

    /// `y[rows, out] = x[rows, inp]·Wᵀ + b`.
    pub(crate) fn forward(&self, p: &[f32], x: &[f32], rows: usize, y: &mut [f32]) {
        let (w, bias) = (
            &p[self.w..self.w + self.out * self.inp],
            &p[self.b..self.b + self.out],
        );
        assert!(x.len() >= rows * self.inp && y.len() >= rows * self.out);
        for row in y[..rows * self.out].chunks_exact_mut(self.out) {
            row.copy_from_slice(bias);
        }
        // SAFETY: the asserts and the slicing above bound every index sgemm reads
        // (x: rows·inp, W: out·inp read transposed) and writes (y: rows·out).
        unsafe {
            matrixmultiply::sgemm(
                rows,
                self.inp,
                self.out,
                1.0,
                x.as_ptr(),
                self.inp as isize,
                1,
                w.as_ptr(),
                1,
                self.inp as isize,
                1.0,
                y.as_mut_ptr(),
                self.out as isize,
                1,
            );
        }
    }

    /// From `dy[rows, out]`: `dW = dyᵀ·x` and `db = Σ dy` into the gradient buffer
    /// `g`, and `dx = dy·W` where asked.
    pub(crate) fn backward(
        &self,
        p: &[f32],
        x: &[f32],
        dy: &[f32],
        rows: usize,
        g: &mut [f32],
        dx: Option<&mut [f32]>,
    ) {
        let (inp, out) = (self.inp, self.out);
        assert!(x.len() >= rows * inp && dy.len() >= rows * out);
        let dw = &mut g[self.w..self.w + out * inp];
        // SAFETY: dy is read as its transpose [out, rows], x as [rows, inp], dW written
        // [out, inp]: all within the lengths asserted and sliced above.
        unsafe {
            matrixmultiply::sgemm(
                out,
                rows,
                inp,
                1.0,
                dy.as_ptr(),
                1,
                out as isize,
                x.as_ptr(),
                inp as isize,
                1,
                0.0,
                dw.as_mut_ptr(),
                inp as isize,
                1,
            );
        }
        let db = &mut g[self.b..self.b + out];
        db.fill(0.0);
        for row in dy[..rows * out].chunks_exact(out) {
            for (d, v) in db.iter_mut().zip(row) {
                *d += v;
            }
        }
        if let Some(dx) = dx {
            self.input_grad(p, dy, rows, dx, false);
        }
    }

    /// `dx[rows, inp] = dy·W` (or `+=` with `accumulate`).
    pub(crate) fn input_grad(
        &self,
        p: &[f32],
        dy: &[f32],
        rows: usize,
        dx: &mut [f32],
        accumulate: bool,
    ) {
        let (inp, out) = (self.inp, self.out);
        let w = &p[self.w..self.w + out * inp];
        assert!(dy.len() >= rows * out && dx.len() >= rows * inp);
        // SAFETY: dy [rows, out] · W [out, inp] → dx [rows, inp], within bounds.
        unsafe {
            matrixmultiply::sgemm(
                rows,
                out,
                inp,
                1.0,
                dy.as_ptr(),
                out as isize,
                1,
                w.as_ptr(),
                inp as isize,
                1,
                if accumulate { 1.0 } else { 0.0 },
                dx.as_mut_ptr(),
                inp as isize,
                1,
            );
        }
    }
}

/// tanh in f32 by Eigen's rational approximation (`generic_fast_tanh_float`): a
/// polynomial ratio that the compiler vectorises, within a few ulp of tanh (libm's
/// `tanhf` per element would cost as much as the products).
pub(crate) fn tanh_in_place(v: &mut [f32]) {
    for y in v {
        *y = fast_tanh(*y);
    }
}

/// [`tanh_in_place`] of one value.
#[inline]
pub(crate) fn fast_tanh(y: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    const A1: f32 = 4.893_524_6e-3;
    const A3: f32 = 6.372_619_3e-4;
    const A5: f32 = 1.485_722_4e-5;
    const A7: f32 = 5.122_297e-8;
    const A9: f32 = -8.604_672e-11;
    const A11: f32 = 2.000_188e-13;
    const A13: f32 = -2.760_768_5e-16;
    const B0: f32 = 4.893_525e-3;
    const B2: f32 = 2.268_434_6e-3;
    const B4: f32 = 1.185_347e-4;
    const B6: f32 = 1.198_258_4e-6;
    let x = y.clamp(-CLAMP, CLAMP);
    let x2 = x * x;
    let p = x * (A1 + x2 * (A3 + x2 * (A5 + x2 * (A7 + x2 * (A9 + x2 * (A11 + x2 * A13))))));
    let q = B0 + x2 * (B2 + x2 * (B4 + x2 * B6));
    // Near 0 the ratio loses the last bits that x itself has.
    if x.abs() < 4e-4 {
        x
    } else {
        p / q
    }
}
