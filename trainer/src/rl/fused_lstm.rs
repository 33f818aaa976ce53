//! The fused LSTM: the whole recurrence of a sequence as **one** burn op with a hand-written
//! backward, through burn's backend-extension route (`#[backend_extension]`, implemented for
//! `Flex` and for `Autodiff<Flex>`).
//!
//! Why: on CPU, burn's op-by-op LSTM spends most of its time in element-wise sigmoid/tanh
//! (scalar libm calls, each recomputed in backward) and in per-op overhead (FINDINGS.md). Here
//! the op takes `s_T`, `W_ih`, `b`, `W_hh` and the mask:
//!
//! - forward, per chunk of rows: the input projection `s_T W_ih` of all lags in one gemm, then
//!   per lag one `[rows, H] x [H, 4H]` gemm, branch-free exp-based sigmoid/tanh over contiguous
//!   slices (AVX-512 where the CPU has it) and the cell update; gate activations, `c_{t-1}`,
//!   `tanh(c_t)` and `h_{t-1}` are saved when the output is tracked;
//! - backward: the saved activations give the gate gradients without recomputing any
//!   transcendental; one `[rows, 4H] x [4H, H]` gemm per lag for `dh_{t-1}`; `dW_hh`, `dW_ih`
//!   and `db` over all lags and rows at the end, split by output rows or columns over threads;
//! - batch rows are independent, so rayon splits them into one chunk per thread and each chunk
//!   runs the whole sequence without synchronising;
//! - the megabyte-sized buffers (activations, saved states, `dz`) come from a store of
//!   reused buffers instead of being allocated and zeroed on every call.
//!
//! Semantics are exactly [`TemporalEncoder::forward_composed`](super::models::TemporalEncoder):
//! gate order (input, forget, cell, output), zero initial state, `c_t = m_t (f c_{t-1} + i g)`,
//! `h_t = m_t o tanh(c_t)`. Other backends fall back to the composed path ([`supported`]).

use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Dispatch, DispatchDevice, Flex, backend_extension};
use burn::prelude::*;
use burn::tensor::TensorData;
use rayon::prelude::*;

#[backend_extension(Flex, Autodiff)]
pub trait LstmBackend: Backend {
    /// The LSTM over a window: `s_t: [B, n, d_in]`, `w_ih: [d_in, 4H]`, `bias: [4H]`,
    /// `w_hh: [H, 4H]`, `mask: [B, n]` -> the last hidden state `[B, H]`.
    fn lstm_encode(
        s_t: FloatTensor<Self>,
        w_ih: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        w_hh: FloatTensor<Self>,
        mask: FloatTensor<Self>,
    ) -> FloatTensor<Self>;
}

/// Whether the fused op runs on `device` (flex, with or without autodiff).
pub fn supported(device: &Device) -> bool {
    matches!(
        device.clone().without_autodiff().as_dispatch(),
        DispatchDevice::Flex(_)
    )
}

/// The encoder's forward through the fused op: `s_t: [B, n, d_in]`, `mask: [B, n]`,
/// `w_ih: [d_in, 4H]`, `w_hh: [H, 4H]`, `bias: [4H]` -> `[B, H]`.
pub fn lstm_last_hidden(
    s_t: Tensor<3>,
    mask: Tensor<2>,
    w_ih: Tensor<2>,
    w_hh: Tensor<2>,
    bias: Tensor<1>,
) -> Tensor<2> {
    let out = <Dispatch as LstmBackend>::lstm_encode(
        s_t.into_dispatch(),
        w_ih.into_dispatch(),
        bias.into_dispatch(),
        w_hh.into_dispatch(),
        mask.detach().into_dispatch(),
    );
    Tensor::from_dispatch(out)
}

fn host(t: FlexTensor) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 tensor")
}

fn flex(values: Vec<f32>, shape: impl Into<burn::tensor::Shape>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape.into()))
}

/// The op's inputs on the host, row-major.
#[derive(Debug)]
struct Inputs {
    /// `[B, n, d_in]`
    s_t: Vec<f32>,
    /// `[d_in, 4H]`
    w_ih: Vec<f32>,
    /// `[4H]`
    bias: Vec<f32>,
    /// `[H, 4H]`
    w_hh: Vec<f32>,
    /// `[B, n]`
    mask: Vec<f32>,
    b: usize,
    n: usize,
    d_in: usize,
    h: usize,
}

impl Inputs {
    fn new(
        s_t: FlexTensor,
        w_ih: FlexTensor,
        bias: FlexTensor,
        w_hh: FlexTensor,
        m: FlexTensor,
    ) -> Self {
        let dims = s_t.layout().shape().clone();
        let h = w_hh.layout().shape()[0];
        // The input projection's gemm is what writes the (reused) activation buffer.
        assert!(
            dims[2] > 0 && h > 0,
            "the LSTM needs inputs and hidden units"
        );
        Self {
            s_t: host(s_t),
            w_ih: host(w_ih),
            bias: host(bias),
            w_hh: host(w_hh),
            mask: host(m),
            b: dims[0],
            n: dims[1],
            d_in: dims[2],
            h,
        }
    }
}

impl LstmBackend for Flex {
    fn lstm_encode(
        s_t: FlexTensor,
        w_ih: FlexTensor,
        bias: FlexTensor,
        w_hh: FlexTensor,
        mask: FlexTensor,
    ) -> FlexTensor {
        let x = Inputs::new(s_t, w_ih, bias, w_hh, mask);
        let (b, h) = (x.b, x.h);
        flex(forward(x, false).0, [b, h])
    }
}

/// Backward node of the fused op; parents are `s_t`, `w_ih`, `bias` and `w_hh`.
#[derive(Debug)]
struct LstmEncodeBackward;

impl Backward<Flex, 4> for LstmEncodeBackward {
    type State = Arc<Forward>;

    fn backward(self, ops: Ops<Self::State, 4>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_s, node_w_ih, node_bias, node_w_hh] = ops.parents;
        let dh = host(grads.consume::<Flex>(&ops.node));
        let s = ops.state;
        let x = &s.inputs;
        let (b, n, d_in, h) = (x.b, x.n, x.d_in, x.h);
        let g = 4 * h;
        let (dz, dw_hh) = backward(&s, &dh);
        if let Some(node) = node_w_hh {
            grads.register::<Flex>(node.id, flex(dw_hh, [h, g]));
        }
        if let Some(node) = node_w_ih {
            let dw_ih = weight_grad(&x.s_t, d_in, &dz, g);
            grads.register::<Flex>(node.id, flex(dw_ih, [d_in, g]));
        }
        if let Some(node) = node_bias {
            grads.register::<Flex>(node.id, flex(column_sums(&dz, g), [g]));
        }
        if let Some(node) = node_s {
            // ds_t = dz W_ih^T: [B n, 4H] x [4H, d_in].
            let mut ds = vec![0.0f32; b * n * d_in];
            gemm_strided(
                b * n,
                d_in,
                g,
                &mut ds,
                d_in,
                false,
                &dz,
                g,
                1,
                &x.w_ih,
                1,
                g,
                1,
            );
            grads.register::<Flex>(node.id, flex(ds, [b, n, d_in]));
        }
        scratch::give(dz);
    }
}

/// The sums of the columns of `x: [rows, g]` (row-major), split by columns over the threads:
/// each sum runs over the rows in order, whatever the thread count.
fn column_sums(x: &[f32], g: usize) -> Vec<f32> {
    let mut sums = vec![0.0f32; g];
    let per = g.div_ceil(rayon::current_num_threads().max(1)).max(16);
    sums.par_chunks_mut(per)
        .enumerate()
        .for_each(|(part, acc)| {
            let cols = part * per..part * per + acc.len();
            for row in x.chunks_exact(g) {
                for (a, v) in acc.iter_mut().zip(&row[cols.clone()]) {
                    *a += v;
                }
            }
        });
    sums
}

/// Large scratch buffers reused across calls of the op, so that neither the allocation nor
/// the zeroing of some megabytes per call is paid again. A buffer handed out holds whatever
/// its last user left in it: callers write every element before reading it.
mod scratch {
    use std::sync::Mutex;

    static STORE: Mutex<Vec<Vec<f32>>> = Mutex::new(Vec::new());
    /// Buffers kept at most (a training iteration has fewer alive at once).
    const KEEP: usize = 24;

    /// A buffer of exactly `len` floats with unspecified (stale, but initialised) contents.
    pub(super) fn take(len: usize) -> Vec<f32> {
        let found = {
            let mut store = STORE.lock().unwrap_or_else(|e| e.into_inner());
            // The tightest fit, the most recently returned among equals (likeliest in cache).
            let best = store
                .iter()
                .enumerate()
                .rev()
                .filter(|(_, v)| v.capacity() >= len)
                .min_by_key(|(_, v)| v.capacity())
                .map(|(i, _)| i);
            best.map(|i| store.swap_remove(i))
        };
        match found {
            Some(mut v) => {
                // Only a tail beyond what the buffer held before gets zeroed.
                v.resize(len, 0.0);
                v
            }
            None => vec![0.0; len],
        }
    }

    /// Empties the store.
    #[cfg(test)]
    pub(super) fn clear() {
        STORE.lock().unwrap_or_else(|e| e.into_inner()).clear();
    }

    /// Returns a buffer for later calls.
    pub(super) fn give(v: Vec<f32>) {
        if v.capacity() == 0 {
            return;
        }
        let mut store = STORE.lock().unwrap_or_else(|e| e.into_inner());
        if store.len() < KEEP {
            store.push(v);
        }
    }
}

impl<C: CheckpointStrategy> LstmBackend for Autodiff<Flex, C> {
    fn lstm_encode(
        s_t: FloatTensor<Self>,
        w_ih: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        w_hh: FloatTensor<Self>,
        mask: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        let prep = LstmEncodeBackward
            .prepare::<C>([s_t.node(), w_ih.node(), bias.node(), w_hh.node()])
            .compute_bound()
            .stateful();
        let x = Inputs::new(
            s_t.into_primitive(),
            w_ih.into_primitive(),
            bias.into_primitive(),
            w_hh.into_primitive(),
            mask.into_primitive(),
        );
        let (b, h) = (x.b, x.h);
        match prep {
            OpsKind::Tracked(prep) => {
                let (h_last, fwd) = forward(x, true);
                prep.finish(Arc::new(fwd), flex(h_last, [b, h]))
            }
            OpsKind::UnTracked(prep) => prep.finish(flex(forward(x, false).0, [b, h])),
        }
    }
}

/// What the forward keeps; with `save`, everything backward needs, all row-major `[B, n, .]`.
/// Its buffers go back to the scratch store when it is dropped.
#[derive(Debug)]
struct Forward {
    /// Gate activations (i, f, g, o), `[B, n, 4H]`.
    act: Vec<f32>,
    /// `h_{t-1}`, `[B, n, H]`.
    h_prev: Vec<f32>,
    /// `c_{t-1}`, `[B, n, H]`.
    c_prev: Vec<f32>,
    /// `tanh(c_t)`, `[B, n, H]`.
    tanh_c: Vec<f32>,
    inputs: Inputs,
}

impl Drop for Forward {
    fn drop(&mut self) {
        for v in [
            &mut self.act,
            &mut self.h_prev,
            &mut self.c_prev,
            &mut self.tanh_c,
        ] {
            scratch::give(std::mem::take(v));
        }
    }
}

/// `e^x` without libm: range reduction to `r in [-ln2/2, ln2/2]`, a degree-6 polynomial and an
/// exponent bit shift; branch-free so loops over slices vectorise. Relative error < 5e-7 on
/// [-20, 20] (tested).
#[inline(always)]
fn exp_fast(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    const ROUND: f32 = 12_582_912.0; // 1.5 * 2^23: adding and subtracting rounds to nearest
    let x = x.clamp(-87.0, 88.0);
    let kr = x * LOG2E + ROUND;
    let k = kr - ROUND;
    let r = x - k * LN2_HI - k * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // `kr`'s low mantissa bits hold `2^22 + k`; shifting `bits + 127` into the exponent field
    // drops everything above it and leaves `2^k` (|k| <= 126 after the clamp). Integer ops
    // only: a float-to-int cast would be a saturating conversion that does not vectorise.
    p * f32::from_bits(kr.to_bits().wrapping_add(127) << 23)
}

#[inline(always)]
fn sigmoid_fast(x: f32) -> f32 {
    1.0 / (1.0 + exp_fast(-x))
}

#[inline(always)]
fn tanh_fast(x: f32) -> f32 {
    2.0 / (1.0 + exp_fast(-2.0 * x)) - 1.0
}

/// The activations the cell bodies apply to slices, per instruction set.
trait Activations {
    fn sigmoid(v: &mut [f32]);
    fn tanh(v: &mut [f32]);
}

/// [`sigmoid_fast`] and [`tanh_fast`] element by element, vectorised by the compiler.
struct Portable;

impl Activations for Portable {
    #[inline(always)]
    fn sigmoid(v: &mut [f32]) {
        for x in v {
            *x = sigmoid_fast(*x);
        }
    }

    #[inline(always)]
    fn tanh(v: &mut [f32]) {
        for x in v {
            *x = tanh_fast(*x);
        }
    }
}

/// AVX-512 activations: the same exp (range reduction, degree-6 polynomial by FMA, `vscalefps`
/// for the power of two) and a reciprocal estimate refined by one Newton step instead of a
/// division.
#[cfg(target_arch = "x86_64")]
mod avx512_act {
    use std::arch::x86_64::*;

    #[inline]
    #[target_feature(enable = "avx512f")]
    fn exp16(x: __m512) -> __m512 {
        let x = _mm512_min_ps(
            _mm512_max_ps(x, _mm512_set1_ps(-87.0)),
            _mm512_set1_ps(88.0),
        );
        let k = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
            _mm512_mul_ps(x, _mm512_set1_ps(std::f32::consts::LOG2_E)),
        );
        let r = _mm512_fnmadd_ps(k, _mm512_set1_ps(0.693_145_75), x);
        let r = _mm512_fnmadd_ps(k, _mm512_set1_ps(1.428_606_8e-6), r);
        let mut p = _mm512_set1_ps(1.0 / 720.0);
        for c in [1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0] {
            p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(c));
        }
        _mm512_scalef_ps(p, k)
    }

    /// `mul / (1 + e^(-scale x)) + add`, in place.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn logistic(v: &mut [f32], scale: f32, mul: f32, add: f32) {
        let one = _mm512_set1_ps(1.0);
        let f = |x: __m512| {
            let d = _mm512_add_ps(one, exp16(_mm512_mul_ps(x, _mm512_set1_ps(-scale))));
            let y = _mm512_rcp14_ps(d);
            let y = _mm512_mul_ps(y, _mm512_fnmadd_ps(d, y, _mm512_set1_ps(2.0)));
            _mm512_fmadd_ps(y, _mm512_set1_ps(mul), _mm512_set1_ps(add))
        };
        let mut chunks = v.chunks_exact_mut(16);
        for c in &mut chunks {
            // SAFETY: `c` holds exactly 16 floats.
            unsafe { _mm512_storeu_ps(c.as_mut_ptr(), f(_mm512_loadu_ps(c.as_ptr()))) };
        }
        let rest = chunks.into_remainder();
        if !rest.is_empty() {
            let m: __mmask16 = ((1u32 << rest.len()) - 1) as u16;
            // SAFETY: the mask covers exactly the `rest.len() < 16` floats of `rest`.
            unsafe {
                let x = _mm512_maskz_loadu_ps(m, rest.as_ptr());
                _mm512_mask_storeu_ps(rest.as_mut_ptr(), m, f(x));
            }
        }
    }

    #[target_feature(enable = "avx512f")]
    pub(super) fn sigmoid(v: &mut [f32]) {
        logistic(v, 1.0, 1.0, 0.0)
    }

    /// `tanh(x) = 2 / (1 + e^(-2x)) - 1`.
    #[target_feature(enable = "avx512f")]
    pub(super) fn tanh(v: &mut [f32]) {
        logistic(v, 2.0, 2.0, -1.0)
    }

    /// The AVX-512 activations; only the AVX-512 cell bodies use them, behind [`super::isa`].
    pub(super) struct Avx512;

    impl super::Activations for Avx512 {
        #[inline(always)]
        fn sigmoid(v: &mut [f32]) {
            // SAFETY: only reached from the `avx512` cell bodies, which `isa` selects only on
            // CPUs with AVX-512F.
            unsafe { sigmoid(v) }
        }

        #[inline(always)]
        fn tanh(v: &mut [f32]) {
            // SAFETY: as for `sigmoid`.
            unsafe { tanh(v) }
        }
    }
}

/// One row and lag of the forward: adds the bias to `z: [4H]` and activates these
/// pre-activations in place into (i, f, g, o), then `c = m (f c_prev + i g)`, `tanh_c = tanh(c)`, `h = m o tanh_c`.
#[inline(always)]
fn cell_forward_body<A: Activations>(
    z: &mut [f32],
    bias: &[f32],
    m: f32,
    c_prev: &[f32],
    tanh_c: &mut [f32],
    c_out: &mut [f32],
    h_out: &mut [f32],
) {
    let h = c_prev.len();
    for (z, b) in z.iter_mut().zip(bias) {
        *z += b;
    }
    let (ifg, o) = z.split_at_mut(3 * h);
    let (i_f, gg) = ifg.split_at_mut(2 * h);
    A::sigmoid(i_f);
    A::tanh(gg);
    A::sigmoid(o);
    let (i, f) = i_f.split_at(h);
    // Every slice re-cut to `h`: with the lengths known equal, the loops below carry no bounds
    // checks and vectorise (with them, LLVM kept them scalar).
    let (i, f, gg, o) = (&i[..h], &f[..h], &gg[..h], &o[..h]);
    let (c_out, tanh_c, h_out) = (&mut c_out[..h], &mut tanh_c[..h], &mut h_out[..h]);
    for j in 0..h {
        let c = m * (f[j] * c_prev[j] + i[j] * gg[j]);
        c_out[j] = c;
        tanh_c[j] = c;
    }
    A::tanh(tanh_c);
    for j in 0..h {
        h_out[j] = m * o[j] * tanh_c[j];
    }
}

/// One row and lag of the backward: from the saved activations `a: [4H]`, `c_prev`, `tanh_c`
/// and the incoming `dh`, `dc` (updated in place to `dc_{t-1}`), the pre-activation gradient
/// `d: [4H]`.
#[inline(always)]
fn cell_backward_body(
    a: &[f32],
    c_prev: &[f32],
    tanh_c: &[f32],
    m: f32,
    dh: &[f32],
    dc: &mut [f32],
    d: &mut [f32],
) {
    let h = c_prev.len();
    let (i, rest) = a.split_at(h);
    let (f, rest) = rest.split_at(h);
    let (gg, o) = rest.split_at(h);
    let (d_i, rest) = d.split_at_mut(h);
    let (d_f, rest) = rest.split_at_mut(h);
    let (d_g, d_o) = rest.split_at_mut(h);
    // Re-cut to `h`, as in the forward body, so that the loop vectorises.
    let (i, f, gg, o, tanh_c, c_prev) = (
        &i[..h],
        &f[..h],
        &gg[..h],
        &o[..h],
        &tanh_c[..h],
        &c_prev[..h],
    );
    let (dh, dc) = (&dh[..h], &mut dc[..h]);
    let (d_i, d_f, d_g, d_o) = (&mut d_i[..h], &mut d_f[..h], &mut d_g[..h], &mut d_o[..h]);
    for j in 0..h {
        let th = tanh_c[j];
        let dh_m = dh[j] * m;
        let dc_raw = m * (dc[j] + dh_m * o[j] * (1.0 - th * th));
        d_i[j] = dc_raw * gg[j] * i[j] * (1.0 - i[j]);
        d_f[j] = dc_raw * c_prev[j] * f[j] * (1.0 - f[j]);
        d_g[j] = dc_raw * i[j] * (1.0 - gg[j] * gg[j]);
        d_o[j] = dh_m * th * o[j] * (1.0 - o[j]);
        dc[j] = dc_raw * f[j];
    }
}

/// The same bodies compiled for wider vectors, chosen once at run time ([`isa`]).
#[cfg(target_arch = "x86_64")]
macro_rules! simd_cells {
    ($name:ident, $features:literal, $act:ty) => {
        mod $name {
            #[target_feature(enable = $features)]
            pub(super) fn cell_forward(
                z: &mut [f32],
                bias: &[f32],
                m: f32,
                cp: &[f32],
                tc: &mut [f32],
                c: &mut [f32],
                h: &mut [f32],
            ) {
                super::cell_forward_body::<$act>(z, bias, m, cp, tc, c, h)
            }

            #[target_feature(enable = $features)]
            pub(super) fn cell_backward(
                a: &[f32],
                cp: &[f32],
                tc: &[f32],
                m: f32,
                dh: &[f32],
                dc: &mut [f32],
                d: &mut [f32],
            ) {
                super::cell_backward_body(a, cp, tc, m, dh, dc, d)
            }
        }
    };
}
#[cfg(target_arch = "x86_64")]
simd_cells!(avx2, "avx2,fma", super::Portable);
#[cfg(target_arch = "x86_64")]
simd_cells!(avx512, "avx512f,avx2,fma", super::avx512_act::Avx512);

/// The widest instruction set the cell bodies are compiled for that this CPU has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Isa {
    Avx512,
    Avx2,
    Portable,
}

fn isa() -> Isa {
    static ISA: std::sync::OnceLock<Isa> = std::sync::OnceLock::new();
    *ISA.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            if has!("avx2") && has!("fma") {
                return if has!("avx512f") {
                    Isa::Avx512
                } else {
                    Isa::Avx2
                };
            }
        }
        Isa::Portable
    })
}

fn cell_forward(
    z: &mut [f32],
    bias: &[f32],
    m: f32,
    cp: &[f32],
    tc: &mut [f32],
    c: &mut [f32],
    h: &mut [f32],
) {
    match isa() {
        // SAFETY: `isa` checked that the CPU has the module's features.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { avx512::cell_forward(z, bias, m, cp, tc, c, h) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { avx2::cell_forward(z, bias, m, cp, tc, c, h) },
        _ => cell_forward_body::<Portable>(z, bias, m, cp, tc, c, h),
    }
}

fn cell_backward(
    a: &[f32],
    cp: &[f32],
    tc: &[f32],
    m: f32,
    dh: &[f32],
    dc: &mut [f32],
    d: &mut [f32],
) {
    match isa() {
        // SAFETY: `isa` checked that the CPU has the module's features.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { avx512::cell_backward(a, cp, tc, m, dh, dc, d) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { avx2::cell_backward(a, cp, tc, m, dh, dc, d) },
        _ => cell_backward_body(a, cp, tc, m, dh, dc, d),
    }
}

/// `dst[m x n] (+)= lhs[m x k] * rhs[k x n]` with explicit row/column strides, single-threaded.
#[allow(clippy::too_many_arguments)]
fn gemm_strided(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    dst_rs: usize,
    accumulate: bool,
    lhs: &[f32],
    lhs_rs: usize,
    lhs_cs: usize,
    rhs: &[f32],
    rhs_rs: usize,
    rhs_cs: usize,
    threads: usize,
) {
    if m == 0 || n == 0 || k == 0 {
        return;
    }
    // Bounds: the last element each operand touches lies inside its slice.
    assert!((m - 1) * dst_rs + n <= dst.len());
    assert!((m - 1) * lhs_rs + (k - 1) * lhs_cs < lhs.len());
    assert!((k - 1) * rhs_rs + (n - 1) * rhs_cs < rhs.len());
    let par = if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: the asserts above keep every strided access inside the three slices, `dst` is
    // borrowed mutably and does not alias the shared operands.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            dst_rs as isize,
            accumulate,
            lhs.as_ptr(),
            lhs_cs as isize,
            lhs_rs as isize,
            rhs.as_ptr(),
            rhs_cs as isize,
            rhs_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            par,
        );
    }
}

/// The length of each of the chunks that `rows` rows are split into over the rayon threads
/// (the last one may be shorter): about one chunk per thread, but no chunk of a single row
/// unless `rows` is 1. gemm multiplies a single row by another kernel, a matrix-vector product
/// that sums in another order, so a lone row would round differently from the same row among
/// others, and the results would depend on the thread count. A chunk of two or more rows
/// rounds every row as one call over all of them does, so with this split the results are the
/// same bit for bit on any number of threads.
fn per_chunk(rows: usize) -> usize {
    if rows < 2 {
        return 1;
    }
    let mut per = rows.div_ceil(rayon::current_num_threads().max(1)).max(2);
    while rows % per == 1 {
        per += 1;
    }
    per
}

/// The forward pass: per rayon chunk of rows, the input projection of all its lags (one gemm),
/// then the recurrence. Returns the last hidden state `[B, H]` and, with `save`, everything
/// backward needs.
fn forward(x: Inputs, save: bool) -> (Vec<f32>, Forward) {
    let (b, n, d_in, h) = (x.b, x.n, x.d_in, x.h);
    let g = 4 * h;
    let rc = per_chunk(b);
    // Every element of these is written before it is read (the initial state's slots are zeroed
    // below), so they come from the scratch store with whatever an earlier call left in them.
    let mut act = scratch::take(b * n * g);
    let mut h_last = vec![0.0; b * h];
    // Without saving, h_prev/c_prev/tanh_c are scratch of one lag per row.
    let per_row = if save { n * h } else { h };
    let mut h_prev = scratch::take(b * per_row);
    let mut c_prev = scratch::take(b * per_row);
    let mut tanh_c = scratch::take(b * per_row);
    let (w, bias) = (&x.w_hh, &x.bias);
    act.par_chunks_mut(rc * n * g)
        .zip(h_prev.par_chunks_mut(rc * per_row))
        .zip(c_prev.par_chunks_mut(rc * per_row))
        .zip(tanh_c.par_chunks_mut(rc * per_row))
        .zip(h_last.par_chunks_mut(rc * h))
        .zip(x.mask.par_chunks(rc * n))
        .zip(x.s_t.par_chunks(rc * n * d_in))
        .for_each(|((((((act, hp), cp), tc), out), m), s_t)| {
            let rows = out.len() / h;
            // h_0 = c_0 = 0 (saved as the first lag's h_{t-1}, c_{t-1}).
            for r in 0..rows {
                hp[r * per_row..r * per_row + h].fill(0.0);
                cp[r * per_row..r * per_row + h].fill(0.0);
            }
            // s_t W_ih for all lags of these rows (the bias is added in the cell); overwrites
            // the chunk of `act`.
            gemm_strided(
                rows * n,
                g,
                d_in,
                act,
                g,
                false,
                s_t,
                d_in,
                1,
                &x.w_ih,
                g,
                1,
                1,
            );
            let mut c_cur = vec![0.0f32; h];
            let mut h_cur = vec![0.0f32; h];
            for t in 0..n {
                let slot = |r: usize| if save { r * n * h + t * h } else { r * h };
                // z = s_t W_ih + h_{t-1} W_hh (h_0 = 0: nothing to add at t = 0).
                if t > 0 {
                    let hp_stride = if save { n * h } else { h };
                    gemm_strided(
                        rows,
                        g,
                        h,
                        &mut act[t * g..],
                        n * g,
                        true,
                        &hp[slot(0)..],
                        hp_stride,
                        1,
                        w,
                        g,
                        1,
                        1,
                    );
                }
                for r in 0..rows {
                    let z = &mut act[r * n * g + t * g..r * n * g + (t + 1) * g];
                    let s = slot(r);
                    cell_forward(
                        z,
                        bias,
                        m[r * n + t],
                        &cp[s..s + h],
                        &mut tc[s..s + h],
                        &mut c_cur,
                        &mut h_cur,
                    );
                    if t + 1 < n {
                        let s_next = if save { s + h } else { s };
                        hp[s_next..s_next + h].copy_from_slice(&h_cur);
                        cp[s_next..s_next + h].copy_from_slice(&c_cur);
                    } else {
                        out[r * h..(r + 1) * h].copy_from_slice(&h_cur);
                    }
                }
            }
        });
    let kept = Forward {
        act,
        h_prev,
        c_prev,
        tanh_c,
        inputs: x,
    };
    (h_last, kept)
}

/// The backward recurrence: `dh: [B, H]` (gradient of the last hidden state) -> (`dz: [B, n, 4H]`,
/// the pre-activation gradient, and `dW_hh: [H, 4H]`).
fn backward(s: &Forward, dh_last: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let (b, n, h) = (s.inputs.b, s.inputs.n, s.inputs.h);
    let g = 4 * h;
    let rc = per_chunk(b);
    // W_hh^T as a row-major [4H, H] copy: the per-lag gemm reads its right-hand side row by
    // row, which runs at about twice the speed of reading W_hh column by column.
    let w = &s.inputs.w_hh;
    let mut w_t = vec![0.0f32; g * h];
    for (j, row) in w.chunks_exact(g).enumerate() {
        for (k, &v) in row.iter().enumerate() {
            w_t[k * h + j] = v;
        }
    }

    // Every element is written by `cell_backward` before anything reads it.
    let mut dz = scratch::take(b * n * g);
    dz.par_chunks_mut(rc * n * g)
        .zip(dh_last.par_chunks(rc * h))
        .enumerate()
        .for_each(|(chunk, (dz, dh_last))| {
            let rows = dh_last.len() / h;
            let r0 = chunk * rc;
            let mut dh = dh_last.to_vec(); // [rows, H]
            let mut dc = vec![0.0f32; rows * h];
            for t in (0..n).rev() {
                for r in 0..rows {
                    let rg = r0 + r;
                    let a = &s.act[rg * n * g + t * g..rg * n * g + (t + 1) * g];
                    let o3 = rg * n * h + t * h;
                    let (cp, tc) = (&s.c_prev[o3..o3 + h], &s.tanh_c[o3..o3 + h]);
                    let mt = s.inputs.mask[rg * n + t];
                    let d = &mut dz[r * n * g + t * g..r * n * g + (t + 1) * g];
                    let (dhr, dcr) = (&dh[r * h..(r + 1) * h], &mut dc[r * h..(r + 1) * h]);
                    cell_backward(a, cp, tc, mt, dhr, dcr, d);
                }
                // dh_{t-1} = dz_t W_hh^T (h_0 is a constant: nothing below t = 0).
                if t > 0 {
                    gemm_strided(
                        rows,
                        h,
                        g,
                        &mut dh,
                        h,
                        false,
                        &dz[t * g..],
                        n * g,
                        1,
                        &w_t,
                        h,
                        1,
                        1,
                    );
                }
            }
        });
    // dW_hh = sum over rows and lags of h_{t-1}^T dz_t.
    let dw = weight_grad(&s.h_prev, h, &dz, g);
    (dz, dw)
}

/// `x^T dz` for `x: [rows, d]` and `dz: [rows, g]` (both row-major) -> `[d, g]`: one gemm per
/// thread over its share of the output rows ([`per_chunk`]; gemm's own threading barely scales
/// at these sizes).
fn weight_grad(x: &[f32], d: usize, dz: &[f32], g: usize) -> Vec<f32> {
    let rows = dz.len() / g;
    let mut dw = vec![0.0f32; d * g];
    let per = per_chunk(d);
    dw.par_chunks_mut(per * g)
        .enumerate()
        .for_each(|(part, dw)| {
            let out_rows = dw.len() / g;
            gemm_strided(
                out_rows,
                g,
                rows,
                dw,
                g,
                false,
                &x[part * per..],
                1,
                d,
                dz,
                g,
                1,
                1,
            );
        });
    dw
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::models::TemporalEncoderConfig;
    use burn::module::Param;
    use burn::nn::{LstmConfig, LstmState};

    #[test]
    fn fast_exp_and_activations_are_accurate() {
        for k in -2000..=2000 {
            let x = k as f32 * 0.01;
            let rel = (exp_fast(x) - x.exp()).abs() / x.exp();
            assert!(rel < 5e-7, "exp({x}): rel err {rel}");
            assert!((sigmoid_fast(x) - 1.0 / (1.0 + (-x).exp())).abs() < 1e-6);
            assert!((tanh_fast(x) - x.tanh()).abs() < 1e-6, "tanh({x})");
        }
        // Saturation instead of overflow or NaN far outside the range.
        assert!((0.0..1e-37).contains(&exp_fast(-1000.0)));
        assert!(exp_fast(1000.0).is_finite());
        assert!(sigmoid_fast(-1000.0) < 1e-37 && sigmoid_fast(1000.0) == 1.0);
        assert_eq!((tanh_fast(-1000.0), tanh_fast(1000.0)), (-1.0, 1.0));
    }

    /// The AVX-512 activations against libm, on slices with a masked remainder (skipped on CPUs
    /// without AVX-512F, where they are never chosen).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx512_activations_are_accurate() {
        if !std::arch::is_x86_feature_detected!("avx512f") {
            eprintln!("no AVX-512F on this CPU: nothing to check");
            return;
        }
        let xs: Vec<f32> = (-2000..=2000)
            .map(|k| k as f32 * 0.01)
            .chain([-1000.0, 1000.0])
            .collect();
        let (mut s, mut t) = (xs.clone(), xs.clone());
        // SAFETY: the CPU has AVX-512F (checked above).
        unsafe {
            avx512_act::sigmoid(&mut s);
            avx512_act::tanh(&mut t);
        }
        for ((&x, &s), &t) in xs.iter().zip(&s).zip(&t) {
            assert!(
                (s - 1.0 / (1.0 + (-x).exp())).abs() < 1e-6,
                "sigmoid({x}) = {s}"
            );
            assert!((t - x.tanh()).abs() < 1e-6, "tanh({x}) = {t}");
        }
        let n = xs.len();
        assert!(s[n - 2] < 1e-37 && s[n - 1] == 1.0);
        assert_eq!((t[n - 2], t[n - 1]), (-1.0, 1.0));
    }

    fn data(t: Tensor<2>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// Copies our packed weights into burn's `Lstm` (gate order i, f, g(cell), o).
    fn burn_lstm_like(enc: &crate::rl::models::TemporalEncoder, device: &Device) -> burn::nn::Lstm {
        let h = enc.d_hidden;
        let d_in = enc.w_ih.dims()[0];
        let mut lstm = LstmConfig::new(d_in, h, true).init(device);
        let gate = |k: usize, w: &Param<Tensor<2>>| w.val().narrow(1, k * h, h).into_data();
        let bias = |k: usize| enc.bias.val().narrow(0, k * h, h).into_data();
        let set = |gc: &mut burn::nn::GateController, k: usize| {
            gc.input_transform.weight = Param::from_data(gate(k, &enc.w_ih), device);
            gc.input_transform.bias = Some(Param::from_data(bias(k), device));
            gc.hidden_transform.weight = Param::from_data(gate(k, &enc.w_hh), device);
            gc.hidden_transform.bias = Some(Param::from_data(
                TensorData::new(vec![0.0f32; h], [h]),
                device,
            ));
        };
        set(&mut lstm.input_gate, 0);
        set(lstm.forget_gate.as_mut().unwrap(), 1);
        set(&mut lstm.cell_gate, 2);
        set(&mut lstm.output_gate, 3);
        lstm
    }

    /// An encoder (`[b, n, d_in, h]`, weights from `seed`) and a synthetic window batch (from
    /// `batch_seed`) with its `s_t` and mask as tensors.
    struct Window {
        enc: crate::rl::models::TemporalEncoder,
        batch: crate::rl::replay::HostBatch,
        s_t: Tensor<3>,
        mask: Tensor<2>,
    }

    fn window(device: &Device, [b, n, d_in, h]: [usize; 4], seed: u64, batch_seed: u64) -> Window {
        let enc = TemporalEncoderConfig::new()
            .with_d_input(d_in)
            .with_d_hidden(h)
            .with_seed(seed)
            .init(device);
        let rc = crate::rl::replay::ReplayConfig {
            seq_len: n,
            d_lag: d_in,
            ..Default::default()
        };
        let batch = crate::rl::replay::HostBatch::synthetic(&rc, b, batch_seed);
        let s_t = Tensor::<3>::from_data(TensorData::new(batch.s_t.clone(), [b, n, d_in]), device);
        let mask = Tensor::<2>::from_data(TensorData::new(batch.mask.clone(), [b, n]), device);
        Window {
            enc,
            batch,
            s_t,
            mask,
        }
    }

    /// The scratch store hands out buffers with an earlier call's contents: poisoned with NaN,
    /// the op's outputs and gradients stay those of a clean run, bit for bit.
    #[test]
    fn stale_scratch_buffers_are_never_read() {
        let device = Device::flex().autodiff();
        let (b, n, d_in, h) = (6, 9, 5, 8);
        let Window {
            mut enc,
            batch: _,
            s_t,
            mask,
        } = window(&device, [b, n, d_in, h], 4, 2);
        enc.fused = true;
        let run = || {
            // Untracked first (the scratch-only path), then tracked with its backward.
            let mut values = data(
                enc.valid()
                    .forward(s_t.clone().inner(), mask.clone().inner()),
            );
            let out = enc.forward(s_t.clone(), mask.clone());
            values.extend(data(out.clone().inner()));
            let grads = out.powi_scalar(2).sum().backward();
            let grad = |p: &burn::module::Param<Tensor<2>>| data(p.val().grad(&grads).unwrap());
            let mut g = grad(&enc.w_ih);
            g.extend(
                enc.bias
                    .val()
                    .grad(&grads)
                    .unwrap()
                    .into_data()
                    .try_to_vec::<f32>()
                    .unwrap(),
            );
            (values, g, grad(&enc.w_hh))
        };
        let clean = run();
        scratch::clear();
        for len in [b * n * 4 * h, b * n * h, b * h] {
            for _ in 0..4 {
                scratch::give(vec![f32::NAN; len]);
            }
        }
        let poisoned = run();
        assert!(
            clean
                .0
                .iter()
                .chain(&clean.1)
                .chain(&clean.2)
                .all(|v| v.is_finite())
        );
        assert!(
            clean == poisoned,
            "a stale scratch value reached the results"
        );
    }

    /// No chunk of a single row unless there is one row, no chunk longer than the rows, and no
    /// more chunks than threads.
    #[test]
    fn chunks_never_hold_a_lone_row() {
        for threads in 1..=9 {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            for rows in 1..=130 {
                let per = pool.install(|| per_chunk(rows));
                let last = rows - (rows - 1) / per * per;
                assert!(
                    per >= 1 && per <= rows,
                    "{rows} rows, {threads} threads: {per}"
                );
                assert!(
                    rows == 1 || last >= 2,
                    "{rows} rows, {threads} threads: {per}"
                );
                assert!(rows.div_ceil(per) <= threads.max(1), "{rows} rows: {per}");
            }
        }
    }

    /// The acting path (untracked, batches of 1 to 24 windows as envs finish) and an update's
    /// gradients are the same bit for bit on 1 to 8 threads, at the sizes where gemm's kernel for
    /// a single row sums in another order than its kernel for several (a 128-unit LSTM over 36
    /// inputs).
    #[test]
    fn results_do_not_depend_on_threads() {
        let device = Device::flex().autodiff();
        let (n, d_in, h) = (10, 36, 128);
        let pools: Vec<_> = [1, 2, 3, 8]
            .into_iter()
            .map(|t| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(t)
                    .build()
                    .unwrap()
            })
            .collect();
        let each = |f: &(dyn Fn() -> Vec<f32> + Sync)| -> Vec<Vec<f32>> {
            pools.iter().map(|p| p.install(f)).collect()
        };
        for b in [1, 2, 3, 5, 7, 13, 24] {
            let Window {
                mut enc, s_t, mask, ..
            } = window(&device, [b, n, d_in, h], 5, b as u64);
            enc.fused = true;
            let acted = each(&|| {
                data(
                    enc.valid()
                        .forward(s_t.clone().inner(), mask.clone().inner()),
                )
            });
            assert!(acted.iter().all(|a| *a == acted[0]), "acting, {b} windows");
        }
        for b in [3, 5] {
            let Window {
                mut enc, s_t, mask, ..
            } = window(&device, [b, n, d_in, h], 6, 10 + b as u64);
            enc.fused = true;
            let grads = each(&|| {
                let grads = enc
                    .forward(s_t.clone(), mask.clone())
                    .powi_scalar(2)
                    .sum()
                    .backward();
                let mut g = data(enc.w_ih.val().grad(&grads).unwrap());
                g.extend(data(enc.w_hh.val().grad(&grads).unwrap()));
                g
            });
            assert!(
                grads.iter().all(|g| *g == grads[0]),
                "gradients, {b} windows"
            );
        }
    }

    #[test]
    fn fused_matches_burn_lstm_outputs_and_gradients() {
        let device = Device::flex().autodiff();
        let (b, n, d_in, h) = (5, 7, 6, 8);
        let Window {
            mut enc,
            batch,
            s_t,
            mask,
        } = window(&device, [b, n, d_in, h], 3, 9);
        let ones = Tensor::<2>::ones([b, n], &device);
        // Weighted sum of the last hidden state, so that every output element matters.
        let weights = Tensor::<2>::from_data(
            TensorData::new(
                (0..b * h)
                    .map(|k| ((k * 7 % 11) as f32 - 5.0) / 5.0)
                    .collect::<Vec<_>>(),
                [b, h],
            ),
            &device,
        );

        // burn's own Lstm on unpadded windows.
        let lstm = burn_lstm_like(&enc, &device);
        let s_leaf = s_t.clone().require_grad();
        let (_, state): (Tensor<3>, LstmState<2>) = lstm.forward(s_leaf.clone(), None);
        let reference_out = data(state.hidden.clone().inner());
        let grads = (state.hidden * weights.clone()).sum().backward();
        let ref_ds = s_leaf
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let ref_dw_in: Vec<f32> = [
            &lstm.input_gate,
            lstm.forget_gate.as_ref().unwrap(),
            &lstm.cell_gate,
            &lstm.output_gate,
        ]
        .iter()
        .map(|gc| gc.hidden_transform.weight.val().grad(&grads).unwrap())
        .map(|t| t.into_data().try_to_vec::<f32>().unwrap())
        .collect::<Vec<_>>()
        .concat();

        enc.fused = true;
        let s_leaf = s_t.clone().require_grad();
        let out = enc.forward(s_leaf.clone(), ones.clone());
        let fused_out = data(out.clone().inner());
        let grads = (out * weights.clone()).sum().backward();
        let ds = s_leaf
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let dw = enc.w_hh.val().grad(&grads).unwrap(); // [H, 4H] -> per gate blocks
        let dw_blocks: Vec<f32> = (0..4)
            .flat_map(|k| data(dw.clone().narrow(1, k * h, h)))
            .collect();

        let close = |a: &[f32], b: &[f32], what: &str| {
            let scale = b.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
            let err = a
                .iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f32::max);
            assert!(err <= 1e-4 * scale, "{what}: max err {err} (scale {scale})");
        };
        close(&fused_out, &reference_out, "hidden state");
        close(&ds, &ref_ds, "input gradient");
        close(&dw_blocks, &ref_dw_in, "W_hh gradient");

        // With padding: the fused op, the composed path and burn's Lstm on the unpadded suffix.
        enc.fused = true;
        let fused = data(enc.forward(s_t.clone(), mask.clone()).inner());
        enc.fused = false;
        let composed = data(enc.forward(s_t.clone(), mask.clone()).inner());
        close(&fused, &composed, "padded: fused vs composed");
        for row in 0..b {
            let pad = batch.mask[row * n..(row + 1) * n]
                .iter()
                .filter(|&&m| m == 0.0)
                .count();
            let suffix = s_t.clone().narrow(0, row, 1).narrow(1, pad, n - pad);
            let (_, st) = lstm.forward(suffix, None);
            close(
                &fused[row * h..(row + 1) * h],
                &data(st.hidden.inner()),
                "padded row vs suffix",
            );
        }
    }

    #[test]
    fn fused_gradients_match_composed_with_padding() {
        let device = Device::flex().autodiff();
        let (b, n, d_in, h) = (6, 5, 4, 8);
        let Window {
            mut enc,
            batch: _,
            s_t,
            mask,
        } = window(&device, [b, n, d_in, h], 5, 4);
        let grads_of = |enc: &crate::rl::models::TemporalEncoder| {
            let out = enc.forward(s_t.clone(), mask.clone());
            let g = (out.clone() * out).sum().backward();
            [&enc.w_ih, &enc.w_hh]
                .iter()
                .flat_map(|p| data(p.val().grad(&g).unwrap()))
                .chain(
                    enc.bias
                        .val()
                        .grad(&g)
                        .unwrap()
                        .into_data()
                        .try_to_vec::<f32>()
                        .unwrap(),
                )
                .collect::<Vec<f32>>()
        };
        enc.fused = false;
        let composed = grads_of(&enc);
        enc.fused = true;
        let fused = grads_of(&enc);
        let scale = composed.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
        let err = fused
            .iter()
            .zip(&composed)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max);
        assert!(
            err <= 1e-4 * scale,
            "parameter gradients: max err {err} (scale {scale})"
        );
        assert!(supported(&device) && supported(&Device::flex()));
    }
}
