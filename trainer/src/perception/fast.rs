//! The frozen encoder's forward pass on the CPU without burn: the same function as
//! [`Encoder::forward`]'s mean latent (DroNet `F_DN` on both cameras, then `q_RGBD`'s hidden
//! layer and the `mu` half of its output; the paper, appendix A), for inference only.
//!
//! - Activations are NHWC (channels innermost), every channel count rounded up to a multiple of
//!   8 with zero weights and biases, so the extra channels stay exactly zero throughout.
//! - A convolution is direct: each output pixel's accumulators are one or two 8-lane vectors of
//!   output channels, `T` output pixels at a time share every weight load, and the inputs sit in
//!   zero-padded buffers, so the inner loops have no edge cases. Bias, ReLU and the residual
//!   sum are fused into the convolutions; the max pool writes the block input twice (as is,
//!   for the shortcut, and rectified and padded, for the first convolution).
//! - The dense head reads the NHWC features through a row permutation of the hidden layer's
//!   weights made at load, skips the features that ReLU zeroed, and computes only `mu`.
//! - Views run in parallel on rayon, one chunk of views per thread, each chunk with its own
//!   buffers, kept across calls: once a batch of the largest size has run, nothing is allocated.
//!   Every view's arithmetic is the same whatever the thread count, so latents do not depend on
//!   it; they match burn's to float rounding (the sums run in another order).
//! - The kernels are written once over 8-lane vectors ([`Lanes`]): portable Rust, and on x86-64
//!   CPUs with AVX2 and FMA the same bodies on AVX2 registers, chosen at run time.

use super::config::Dims;
use super::model::{Conv, Encoder};
use rayon::prelude::*;
use renderer::ImageBatch;

/// Channel counts are padded to a multiple of this.
const LANES: usize = 8;

/// Camera images that do not fit the encoder.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "encoder expects pairs of {want_width} x {want_height} camera images, got {images} of {width} x {height}"
)]
pub struct InputMismatch {
    pub want_width: usize,
    pub want_height: usize,
    pub images: usize,
    pub width: usize,
    pub height: usize,
}

/// One convolution's weights for the NHWC kernels.
struct ConvW {
    k: usize,
    stride: usize,
    /// Input channels as stored in the input buffer (padded).
    cin: usize,
    /// Output channels (padded to a multiple of `cb`).
    cout: usize,
    /// Output channels per accumulator block: 8 or 16.
    cb: usize,
    /// `[cout / cb][k][k][cin][cb]`.
    w: Vec<f32>,
    /// `[cout]`.
    bias: Vec<f32>,
}

fn pad_to(n: usize, m: usize) -> usize {
    n.div_ceil(m) * m
}

fn values<const D: usize>(t: burn::Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("f32 parameters")
}

impl ConvW {
    /// From burn's `[out, in, k, k]`, reading `cin` (padded) input channels.
    fn new(conv: &Conv, cin: usize) -> Self {
        let [co, ci, k, k2] = conv.weight.val().dims();
        assert!(k == k2 && conv.padding == k / 2 && ci <= cin);
        let src = values(conv.weight.val());
        let cb = if pad_to(co, LANES).is_multiple_of(16) {
            16
        } else {
            8
        };
        let cout = pad_to(co, cb);
        let mut w = vec![0.0; cout * k * k * cin];
        for o in 0..co {
            let (blk, lane) = (o / cb, o % cb);
            for i in 0..ci {
                for ky in 0..k {
                    for kx in 0..k {
                        let dst = (((blk * k + ky) * k + kx) * cin + i) * cb + lane;
                        w[dst] = src[((o * ci + i) * k + ky) * k + kx];
                    }
                }
            }
        }
        let mut bias = values(conv.bias.val());
        bias.resize(cout, 0.0);
        Self {
            k,
            stride: conv.stride,
            cin,
            cout,
            cb,
            w,
            bias,
        }
    }
}

/// Eight f32 lanes: the arithmetic of the kernels. [`Plain`] is portable Rust; on x86-64,
/// [`Avx2`] is one AVX2 register with fused multiply-adds.
trait Lanes: Copy {
    type V: Copy;
    fn load(self, x: &[f32; 8]) -> Self::V;
    fn splat(self, x: f32) -> Self::V;
    /// `a * b + c`
    fn madd(self, a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    fn add(self, a: Self::V, b: Self::V) -> Self::V;
    fn max(self, a: Self::V, b: Self::V) -> Self::V;
    fn relu(self, a: Self::V) -> Self::V;
    fn store(self, a: Self::V, out: &mut [f32; 8]);
    /// Scalar `a * b + c`, fused where `madd` is.
    fn madd1(self, a: f32, b: f32, c: f32) -> f32;
}

#[derive(Clone, Copy)]
struct Plain;

impl Lanes for Plain {
    type V = [f32; 8];
    #[inline(always)]
    fn load(self, x: &[f32; 8]) -> [f32; 8] {
        *x
    }
    #[inline(always)]
    fn splat(self, x: f32) -> [f32; 8] {
        [x; 8]
    }
    #[inline(always)]
    fn madd(self, a: [f32; 8], b: [f32; 8], mut c: [f32; 8]) -> [f32; 8] {
        for l in 0..8 {
            c[l] += a[l] * b[l];
        }
        c
    }
    #[inline(always)]
    fn add(self, mut a: [f32; 8], b: [f32; 8]) -> [f32; 8] {
        for l in 0..8 {
            a[l] += b[l];
        }
        a
    }
    #[inline(always)]
    fn max(self, mut a: [f32; 8], b: [f32; 8]) -> [f32; 8] {
        for l in 0..8 {
            a[l] = a[l].max(b[l]);
        }
        a
    }
    #[inline(always)]
    fn relu(self, a: [f32; 8]) -> [f32; 8] {
        a.map(|x| x.max(0.0))
    }
    #[inline(always)]
    fn store(self, a: [f32; 8], out: &mut [f32; 8]) {
        *out = a;
    }
    #[inline(always)]
    fn madd1(self, a: f32, b: f32, c: f32) -> f32 {
        c + a * b
    }
}

/// An NHWC buffer region: `h x w` pixels of `c` channels, inside rows of `w + 2 pad` pixels
/// with `pad` rows and columns of zeros around it.
#[derive(Clone, Copy)]
struct Map {
    h: usize,
    w: usize,
    c: usize,
    pad: usize,
}

impl Map {
    fn row(&self) -> usize {
        self.w + 2 * self.pad
    }
    fn len(&self) -> usize {
        (self.h + 2 * self.pad) * self.row() * self.c
    }
    /// Index of channel 0 of interior pixel `(y, x)`.
    fn at(&self, y: usize, x: usize) -> usize {
        ((y + self.pad) * self.row() + x + self.pad) * self.c
    }
}

/// How a convolution's accumulators start: at the bias, or at the output plus the bias.
#[derive(Clone, Copy, PartialEq)]
enum Start {
    Bias,
    AddToOutput,
}

/// `out (+)= conv(input) + bias`, optionally rectified. `input` is padded by the convolution's
/// padding (`inp.pad == k / 2`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn conv<S: Lanes>(
    s: S,
    c: &ConvW,
    input: &[f32],
    inp: Map,
    out: &mut [f32],
    om: Map,
    start: Start,
    relu: bool,
) {
    debug_assert!(inp.pad == c.k / 2 && inp.c == c.cin && om.c == c.cout);
    if c.cb == 16 {
        conv_blocks::<S, 2, 4>(s, c, input, inp, out, om, start, relu);
    } else {
        conv_blocks::<S, 1, 8>(s, c, input, inp, out, om, start, relu);
    }
}

/// Output channels in blocks of `NV` vectors, output pixels in tiles of `T`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn conv_blocks<S: Lanes, const NV: usize, const T: usize>(
    s: S,
    c: &ConvW,
    input: &[f32],
    inp: Map,
    out: &mut [f32],
    om: Map,
    start: Start,
    relu: bool,
) {
    let (w, _) = c.w.as_chunks::<8>();
    let (bias, _) = c.bias.as_chunks::<8>();
    let n = om.h * om.w;
    let per_block = c.k * c.k * c.cin * NV;
    for (blk, (wb, b)) in w
        .chunks_exact(per_block)
        .zip(bias.chunks_exact(NV))
        .enumerate()
    {
        let mut px = Pixels::new(c, inp, om, blk * NV * 8);
        let mut p = 0;
        while p + T <= n {
            let (base, dst) = px.next::<T>();
            tile::<S, NV, T>(s, c, wb, b, base, dst, input, inp, out, start, relu);
            p += T;
        }
        for _ in p..n {
            let (base, dst) = px.next::<1>();
            tile::<S, NV, 1>(s, c, wb, b, base, dst, input, inp, out, start, relu);
        }
    }
}

/// Walks the output pixels in row-major order: where each one's receptive field starts in the
/// input and where it goes in the output.
struct Pixels {
    /// Column of the next pixel, of `w`.
    x: usize,
    w: usize,
    /// The next pixel's receptive field (input index) and output index.
    base: usize,
    dst: usize,
    /// Input steps: to the next column, and from past a row's last column to the next row.
    col_step: usize,
    row_step: usize,
    /// Output steps: to the next column, and over a row's padding.
    dst_col: usize,
    dst_row_gap: usize,
}

impl Pixels {
    #[inline(always)]
    fn new(c: &ConvW, inp: Map, om: Map, channel0: usize) -> Self {
        let col_step = c.stride * c.cin;
        Self {
            x: 0,
            w: om.w,
            base: 0,
            dst: om.at(0, 0) + channel0,
            col_step,
            row_step: c.stride * inp.row() * c.cin - om.w * col_step,
            dst_col: om.c,
            dst_row_gap: 2 * om.pad * om.c,
        }
    }

    #[inline(always)]
    fn next<const T: usize>(&mut self) -> ([usize; T], [usize; T]) {
        let mut base = [0; T];
        let mut dst = [0; T];
        for t in 0..T {
            base[t] = self.base;
            dst[t] = self.dst;
            self.x += 1;
            self.base += self.col_step;
            self.dst += self.dst_col;
            if self.x == self.w {
                self.x = 0;
                self.base += self.row_step;
                self.dst += self.dst_row_gap;
            }
        }
        (base, dst)
    }
}

/// `T` output pixels (receptive fields at `base` in the input, outputs at `dst`) of one block
/// of `NV` vectors of output channels.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn tile<S: Lanes, const NV: usize, const T: usize>(
    s: S,
    c: &ConvW,
    wb: &[[f32; 8]],
    b: &[[f32; 8]],
    base: [usize; T],
    dst: [usize; T],
    input: &[f32],
    inp: Map,
    out: &mut [f32],
    start: Start,
    relu: bool,
) {
    // One kernel row reads `k * cin` consecutive inputs (NHWC): kernel columns and channels.
    let (k, span) = (c.k, c.k * c.cin);
    let in_row = inp.row() * c.cin;
    let mut bias = [s.splat(0.0); NV];
    for v in 0..NV {
        bias[v] = s.load(&b[v]);
    }
    let mut acc = [bias; T];
    if start == Start::AddToOutput {
        for t in 0..T {
            for (v, a) in acc[t].iter_mut().enumerate() {
                let o = out[dst[t] + 8 * v..][..8].try_into().expect("8 lanes");
                *a = s.add(*a, s.load(o));
            }
        }
    }
    for ky in 0..k {
        let wk = &wb[ky * span * NV..][..span * NV];
        let mut px = [&input[..0]; T];
        for t in 0..T {
            px[t] = &input[base[t] + ky * in_row..][..span];
        }
        for j in 0..span {
            let mut wv = [s.splat(0.0); NV];
            for v in 0..NV {
                wv[v] = s.load(&wk[j * NV + v]);
            }
            for t in 0..T {
                let x = s.splat(px[t][j]);
                for v in 0..NV {
                    acc[t][v] = s.madd(x, wv[v], acc[t][v]);
                }
            }
        }
    }
    for t in 0..T {
        for (v, a) in acc[t].iter().enumerate() {
            let a = if relu { s.relu(*a) } else { *a };
            let o = (&mut out[dst[t] + 8 * v..][..8])
                .try_into()
                .expect("8 lanes");
            s.store(a, o);
        }
    }
}

/// 3 x 3 stride-2 max pool with padding 1 (padding never wins) of `src` (`sm`, unpadded):
/// the result as is into `raw` and rectified into `relu` (`rm`, padded by 1).
#[inline(always)]
fn max_pool<S: Lanes>(l: S, src: &[f32], sm: Map, raw: &mut [f32], relu: &mut [f32], rm: Map) {
    relu[..rm.len()].fill(0.0);
    for yo in 0..rm.h {
        let ys = (2 * yo).saturating_sub(1)..(2 * yo + 2).min(sm.h);
        for xo in 0..rm.w {
            let xs = (2 * xo).saturating_sub(1)..(2 * xo + 2).min(sm.w);
            for v in 0..sm.c / 8 {
                let mut m = l.splat(f32::NEG_INFINITY);
                for y in ys.clone() {
                    for x in xs.clone() {
                        let px = src[sm.at(y, x) + 8 * v..][..8].try_into().expect("8 lanes");
                        m = l.max(m, l.load(px));
                    }
                }
                let o = (yo * rm.w + xo) * sm.c + 8 * v;
                l.store(m, (&mut raw[o..][..8]).try_into().expect("8 lanes"));
                let o = rm.at(yo, xo) + 8 * v;
                l.store(
                    l.relu(m),
                    (&mut relu[o..][..8]).try_into().expect("8 lanes"),
                );
            }
        }
    }
}

/// `dst` (`dm`, padded by 1) = zero-padded ReLU of `src` (unpadded, same size).
#[inline(always)]
fn relu_pad<S: Lanes>(l: S, src: &[f32], dst: &mut [f32], dm: Map) {
    dst[..dm.len()].fill(0.0);
    let (src, _) = src[..dm.h * dm.w * dm.c].as_chunks::<8>();
    let per_row = dm.w * dm.c / 8;
    for (y, row) in src.chunks_exact(per_row).enumerate() {
        let (d, _) = dst[dm.at(y, 0)..][..dm.w * dm.c].as_chunks_mut::<8>();
        for (d, v) in d.iter_mut().zip(row) {
            l.store(l.relu(l.load(v)), d);
        }
    }
}

/// A DroNet residual block's convolutions and its map sizes.
struct BlockW {
    conv1: ConvW,
    conv2: ConvW,
    shortcut: ConvW,
    /// Input map (unpadded).
    inp: Map,
    /// Output map (unpadded).
    out: Map,
}

/// One thread's buffers for a chunk of views and its share of the dense head.
struct Scratch {
    input: Vec<f32>,
    stem: Vec<f32>,
    x_raw: Vec<f32>,
    x_relu: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    hidden: Vec<f32>,
}

/// The encoder's weights in the fast path's layouts, with the map sizes of every layer.
struct Net {
    dims: Dims,
    depth_inv: f32,
    /// The input: 2 channels (grey, depth), padded for the 5 x 5 stem.
    input: Map,
    stem: ConvW,
    stem_out: Map,
    blocks: Vec<BlockW>,
    /// NHWC features per view (padding channels included).
    feat: usize,
    hidden: usize,
    latent: usize,
    /// `[2 feat][hidden]`: burn's `[2F, hidden]` rows permuted to the NHWC features, zero rows
    /// for the padding channels.
    w1: Vec<f32>,
    b1: Vec<f32>,
    /// `[hidden][latent]`: the `mu` columns of the output layer.
    w2: Vec<f32>,
    b2: Vec<f32>,
    /// AVX2 and FMA available (x86-64).
    fma: bool,
}

fn down(n: usize) -> usize {
    n.div_ceil(2)
}

/// Envs of the dense head that share one pass over its weights.
const HEAD_ENVS: usize = 8;

impl Net {
    fn new(encoder: &Encoder, dims: Dims, depth_max_m: f32) -> Self {
        let dn = &encoder.dronet;
        let (h, w) = (dims.cam_height, dims.cam_width);
        let input = Map { h, w, c: 2, pad: 2 };
        let stem = ConvW::new(&dn.stem, 2);
        let stem_out = Map {
            h: down(h),
            w: down(w),
            c: stem.cout,
            pad: 0,
        };
        let mut inp = Map {
            h: down(stem_out.h),
            w: down(stem_out.w),
            ..stem_out
        };
        let mut blocks = Vec::with_capacity(dn.blocks.len());
        for b in &dn.blocks {
            let conv1 = ConvW::new(&b.conv1, inp.c);
            let conv2 = ConvW::new(&b.conv2, conv1.cout);
            let shortcut = ConvW::new(&b.shortcut, inp.c);
            assert_eq!(conv2.cout, shortcut.cout, "block branches of one width");
            let out = Map {
                h: down(inp.h),
                w: down(inp.w),
                c: conv2.cout,
                pad: 0,
            };
            blocks.push(BlockW {
                conv1,
                conv2,
                shortcut,
                inp,
                out,
            });
            inp = out;
        }
        let c_real = dn
            .blocks
            .last()
            .expect("DroNet has residual blocks")
            .conv2
            .bias
            .val()
            .dims()[0];
        let (fh, fw, fc) = (inp.h, inp.w, inp.c);
        let feat = fh * fw * fc;
        let f_real = c_real * fh * fw;
        let [d_in, hidden] = encoder.hidden.weight.val().dims();
        assert_eq!(
            d_in,
            2 * f_real,
            "the hidden layer reads both cameras' features"
        );
        let src = values(encoder.hidden.weight.val());
        let mut w1 = vec![0.0; 2 * feat * hidden];
        for side in 0..2 {
            for ch in 0..c_real {
                for y in 0..fh {
                    for x in 0..fw {
                        let from = side * f_real + (ch * fh + y) * fw + x;
                        let to = side * feat + (y * fw + x) * fc + ch;
                        w1[to * hidden..][..hidden]
                            .copy_from_slice(&src[from * hidden..][..hidden]);
                    }
                }
            }
        }
        let latent = encoder.latent;
        let [h2, d_out] = encoder.out.weight.val().dims();
        assert!(
            h2 == hidden && d_out == 2 * latent,
            "output layer = [mu, log sigma^2]"
        );
        let src = values(encoder.out.weight.val());
        let w2 = (0..hidden)
            .flat_map(|j| src[j * d_out..][..latent].iter().copied())
            .collect();
        let b2 = values(encoder.out.bias.val())[..latent].to_vec();
        Self {
            dims,
            depth_inv: 1.0 / depth_max_m,
            input,
            stem,
            stem_out,
            blocks,
            feat,
            hidden,
            latent,
            w1,
            b1: values(encoder.hidden.bias.val()),
            w2,
            b2,
            fma: has_avx2_fma(),
        }
    }

    fn scratch(&self) -> Scratch {
        let (mut act, mut padded) = (0, 0);
        for b in &self.blocks {
            act = act
                .max(b.inp.h * b.inp.w * b.inp.c)
                .max(b.out.h * b.out.w * b.out.c);
            padded = padded.max((b.inp.h + 2) * (b.inp.w + 2) * b.inp.c.max(b.conv1.cout));
        }
        Scratch {
            input: vec![0.0; self.input.len()],
            stem: vec![0.0; self.stem_out.len()],
            x_raw: vec![0.0; act],
            x_relu: vec![0.0; padded],
            y: vec![0.0; padded],
            z: vec![0.0; act],
            hidden: vec![0.0; HEAD_ENVS * self.hidden],
        }
    }

    /// Features of view `v` of `cams` into `out` (`feat` values).
    #[inline(always)]
    fn view<S: Lanes>(&self, l: S, cams: &ImageBatch, v: usize, s: &mut Scratch, out: &mut [f32]) {
        let im = self.input;
        let gray = cams.channel(v, ImageBatch::GRAY);
        let depth = cams.channel(v, ImageBatch::DEPTH);
        for y in 0..im.h {
            let row = &mut s.input[im.at(y, 0)..][..2 * im.w];
            let (g, d) = (&gray[y * im.w..][..im.w], &depth[y * im.w..][..im.w]);
            for ((px, g), d) in row.chunks_exact_mut(2).zip(g).zip(d) {
                px[0] = *g;
                px[1] = (d * self.depth_inv).clamp(0.0, 1.0);
            }
        }
        conv(
            l,
            &self.stem,
            &s.input,
            im,
            &mut s.stem,
            self.stem_out,
            Start::Bias,
            false,
        );
        let first = self.blocks[0].inp;
        max_pool(
            l,
            &s.stem,
            self.stem_out,
            &mut s.x_raw,
            &mut s.x_relu,
            Map { pad: 1, ..first },
        );
        let last = self.blocks.len() - 1;
        for (i, b) in self.blocks.iter().enumerate() {
            let padded_in = Map { pad: 1, ..b.inp };
            let y = Map {
                pad: 1,
                c: b.conv1.cout,
                ..b.out
            };
            s.y[..y.len()].fill(0.0);
            conv(
                l,
                &b.conv1,
                &s.x_relu,
                padded_in,
                &mut s.y,
                y,
                Start::Bias,
                true,
            );
            let z: &mut [f32] = if i == last { &mut *out } else { &mut s.z };
            conv(
                l,
                &b.shortcut,
                &s.x_raw,
                b.inp,
                z,
                b.out,
                Start::Bias,
                false,
            );
            conv(
                l,
                &b.conv2,
                &s.y,
                y,
                z,
                b.out,
                Start::AddToOutput,
                i == last,
            );
            if i < last {
                relu_pad(l, &s.z, &mut s.x_relu, Map { pad: 1, ..b.out });
                std::mem::swap(&mut s.x_raw, &mut s.z);
            }
        }
    }

    /// `mu` of up to `HEAD_ENVS` envs from their features (`2 feat` each).
    #[inline(always)]
    fn head<S: Lanes>(&self, l: S, feats: &[f32], hidden: &mut [f32], mu: &mut [f32]) {
        let (hd, d_in) = (self.hidden, 2 * self.feat);
        let envs = feats.len() / d_in;
        let hidden = &mut hidden[..envs * hd];
        for h in hidden.chunks_exact_mut(hd) {
            h.copy_from_slice(&self.b1);
        }
        for (i, w) in self.w1.chunks_exact(hd).enumerate() {
            for (h, x) in hidden
                .chunks_exact_mut(hd)
                .zip(feats.iter().skip(i).step_by(d_in))
            {
                if *x != 0.0 {
                    for (a, w) in h.iter_mut().zip(w) {
                        *a = l.madd1(*x, *w, *a);
                    }
                }
            }
        }
        for (h, m) in hidden
            .chunks_exact(hd)
            .zip(mu.chunks_exact_mut(self.latent))
        {
            m.copy_from_slice(&self.b2);
            for (x, w) in h.iter().zip(self.w2.chunks_exact(self.latent)) {
                let x = x.max(0.0);
                if x != 0.0 {
                    for (a, w) in m.iter_mut().zip(w) {
                        *a = l.madd1(x, *w, *a);
                    }
                }
            }
        }
    }

    /// The features of views `first..` into `out` (`feat` each, as many views as fit).
    fn views(&self, cams: &ImageBatch, first: usize, s: &mut Scratch, out: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if self.fma {
            // SAFETY: the CPU supports AVX2 and FMA (`has_avx2_fma`, checked at load).
            return unsafe { avx2::views(self, cams, first, s, out) };
        }
        views_body(Plain, self, cams, first, s, out)
    }

    /// `mu` of the envs whose features are `feats`.
    fn heads(&self, feats: &[f32], s: &mut Scratch, mu: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if self.fma {
            // SAFETY: as in `views`.
            return unsafe { avx2::heads(self, feats, s, mu) };
        }
        heads_body(Plain, self, feats, s, mu)
    }
}

#[inline(always)]
fn views_body<S: Lanes>(
    l: S,
    net: &Net,
    cams: &ImageBatch,
    first: usize,
    s: &mut Scratch,
    out: &mut [f32],
) {
    for (j, f) in out.chunks_exact_mut(net.feat).enumerate() {
        net.view(l, cams, first + j, s, f);
    }
}

#[inline(always)]
fn heads_body<S: Lanes>(l: S, net: &Net, feats: &[f32], s: &mut Scratch, mu: &mut [f32]) {
    let blocks = feats
        .chunks(HEAD_ENVS * 2 * net.feat)
        .zip(mu.chunks_mut(HEAD_ENVS * net.latent));
    for (f, m) in blocks {
        net.head(l, f, &mut s.hidden, m);
    }
}

/// The same bodies on AVX2 + FMA, chosen at run time.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{Lanes, Net, Scratch, heads_body, views_body};
    use renderer::ImageBatch;
    use std::arch::x86_64::*;

    /// One AVX2 register. It exists only inside the `target_feature` functions below, which
    /// run only on CPUs with AVX2 and FMA.
    #[derive(Clone, Copy)]
    pub(super) struct Avx2(());

    // SAFETY (every `unsafe` block of this impl): an `Avx2` exists only on a CPU with AVX2
    // and FMA, and the loads and stores go through references to 8 floats.
    impl Lanes for Avx2 {
        type V = __m256;
        #[inline(always)]
        fn load(self, x: &[f32; 8]) -> __m256 {
            unsafe { _mm256_loadu_ps(x.as_ptr()) }
        }
        #[inline(always)]
        fn splat(self, x: f32) -> __m256 {
            unsafe { _mm256_set1_ps(x) }
        }
        #[inline(always)]
        fn madd(self, a: __m256, b: __m256, c: __m256) -> __m256 {
            unsafe { _mm256_fmadd_ps(a, b, c) }
        }
        #[inline(always)]
        fn add(self, a: __m256, b: __m256) -> __m256 {
            unsafe { _mm256_add_ps(a, b) }
        }
        #[inline(always)]
        fn max(self, a: __m256, b: __m256) -> __m256 {
            unsafe { _mm256_max_ps(a, b) }
        }
        #[inline(always)]
        fn relu(self, a: __m256) -> __m256 {
            unsafe { _mm256_max_ps(a, _mm256_setzero_ps()) }
        }
        #[inline(always)]
        fn store(self, a: __m256, out: &mut [f32; 8]) {
            unsafe { _mm256_storeu_ps(out.as_mut_ptr(), a) }
        }
        #[inline(always)]
        fn madd1(self, a: f32, b: f32, c: f32) -> f32 {
            a.mul_add(b, c)
        }
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) fn views(
        net: &Net,
        cams: &ImageBatch,
        first: usize,
        s: &mut Scratch,
        out: &mut [f32],
    ) {
        views_body(Avx2(()), net, cams, first, s, out)
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) fn heads(net: &Net, feats: &[f32], s: &mut Scratch, mu: &mut [f32]) {
        heads_body(Avx2(()), net, feats, s, mu)
    }
}

fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The fast encoder: its weights and the buffers it keeps across calls.
pub struct FastEncoder {
    net: Net,
    /// One per rayon thread.
    scratch: Vec<Scratch>,
    features: Vec<f32>,
    mu: Vec<f32>,
}

impl FastEncoder {
    /// Copies `encoder`'s weights (trained for `dims`; depth inputs divided by `depth_max_m`).
    pub fn new(encoder: &Encoder, dims: Dims, depth_max_m: f32) -> Self {
        Self {
            net: Net::new(encoder, dims, depth_max_m),
            scratch: Vec::new(),
            features: Vec::new(),
            mu: Vec::new(),
        }
    }

    /// Mean latents `[n, latent]` (row-major) of the `n = cams.images / 2` envs (image
    /// `2 env + side`, side 0 left, 1 right), valid until the next call.
    pub fn encode(&mut self, cams: &ImageBatch) -> Result<&[f32], InputMismatch> {
        let d = self.net.dims;
        if !cams.images.is_multiple_of(2)
            || cams.width != d.cam_width
            || cams.height != d.cam_height
        {
            return Err(InputMismatch {
                want_width: d.cam_width,
                want_height: d.cam_height,
                images: cams.images,
                width: cams.width,
                height: cams.height,
            });
        }
        let net = &self.net;
        let (views, envs) = (cams.images, cams.images / 2);
        self.features.resize(views * net.feat, 0.0);
        self.mu.resize(envs * net.latent, 0.0);
        if views == 0 {
            return Ok(&self.mu);
        }
        let threads = rayon::current_num_threads().clamp(1, views);
        while self.scratch.len() < threads {
            self.scratch.push(net.scratch());
        }
        let per = views.div_ceil(threads);
        self.features
            .par_chunks_mut(per * net.feat)
            .zip(self.scratch.par_iter_mut())
            .enumerate()
            .for_each(|(i, (f, s))| net.views(cams, i * per, s, f));
        let per = envs.div_ceil(threads);
        self.mu
            .par_chunks_mut(per * net.latent)
            .zip(self.features.par_chunks(per * 2 * net.feat))
            .zip(self.scratch.par_iter_mut())
            .for_each(|((m, f), s)| net.heads(f, s, m));
        Ok(&self.mu)
    }
}

#[cfg(test)]
mod tests {
    use super::super::config::{CmSvaeConfig, Dims};
    use super::super::encoder::{EncoderMeta, FrozenEncoder};
    use super::super::model::Encoder;
    use burn::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use renderer::ImageBatch;

    /// Largest `|fast - burn|` allowed, relative to the latents' scale (their largest `|mu|`):
    /// both are f32 sums of the same products in different orders.
    const REL_TOL: f32 = 1e-5;

    fn dims(width: usize, height: usize) -> Dims {
        Dims {
            cam_width: width,
            cam_height: height,
            target_width: 48,
            target_height: 32,
        }
    }

    /// An encoder of random weights (the model's seeded initialisation).
    fn frozen(model: &CmSvaeConfig, dims: Dims, seed: u64) -> FrozenEncoder {
        let device = Device::flex();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let encoder = Encoder::init(model, &dims, &mut rng, &device);
        let meta = EncoderMeta {
            model: model.clone(),
            dims,
            steps: 0,
            dataset_seed: 0,
        };
        FrozenEncoder::new(encoder, meta)
    }

    /// Random grey in [0, 1] and depth in [0, 1.2 depth_max] (some of it clipped).
    fn random_cams(images: usize, d: Dims, depth_max: f32, seed: u64) -> ImageBatch {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut cams = ImageBatch::zeros(images, d.cam_height, d.cam_width);
        for i in 0..images {
            for v in cams.channel_mut(i, ImageBatch::GRAY) {
                *v = rng.random();
            }
            for v in cams.channel_mut(i, ImageBatch::DEPTH) {
                *v = rng.random_range(0.0..1.2 * depth_max);
            }
        }
        cams
    }

    /// The largest error of the fast path against burn's forward, relative to the latents'
    /// scale.
    fn rel_error(enc: &mut FrozenEncoder, cams: &ImageBatch) -> f32 {
        let fast = enc.encode(cams).unwrap();
        let burn = enc.encode_burn(cams).unwrap();
        assert_eq!(fast.len(), burn.len());
        let scale = burn.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        assert!(scale > 0.0, "latents are not all zero");
        let err = fast
            .iter()
            .zip(&burn)
            .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
        err / scale
    }

    fn check(model: &CmSvaeConfig, d: Dims, envs: usize, seed: u64) {
        let mut enc = frozen(model, d, seed);
        let cams = random_cams(2 * envs, d, model.depth_max_m, seed + 1);
        let e = rel_error(&mut enc, &cams);
        assert!(
            e <= REL_TOL,
            "stem {} blocks {:?} at {} x {}: relative error {e:e}",
            model.stem_filters,
            model.block_filters,
            d.cam_width,
            d.cam_height
        );
    }

    #[test]
    fn matches_burn_at_the_committed_widths() {
        check(&CmSvaeConfig::default(), dims(210, 120), 5, 1);
    }

    #[test]
    fn matches_burn_at_the_papers_widths() {
        let model = CmSvaeConfig {
            stem_filters: 32,
            block_filters: [32, 64, 128],
            ..CmSvaeConfig::default()
        };
        check(&model, dims(210, 120), 2, 2);
    }

    /// Channel counts that are not multiples of 8 (padded) and odd image sizes.
    #[test]
    fn matches_burn_at_odd_widths_and_sizes() {
        let model = CmSvaeConfig {
            stem_filters: 6,
            block_filters: [12, 20, 24],
            encoder_hidden: 40,
            ..CmSvaeConfig::default()
        };
        check(&model, dims(83, 47), 3, 3);
    }

    /// The latents are the same bit for bit whatever the thread count, and across calls.
    #[test]
    fn latents_do_not_depend_on_threads() {
        let model = CmSvaeConfig::default();
        let d = dims(84, 48);
        let mut enc = frozen(&model, d, 4);
        let cams = random_cams(14, d, model.depth_max_m, 5);
        let run = |threads: usize, enc: &mut FrozenEncoder| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| enc.encode(&cams).unwrap())
        };
        let one = run(1, &mut enc);
        assert_eq!(one, run(3, &mut enc));
        assert_eq!(one, run(2, &mut enc));
        assert_eq!(one, run(1, &mut enc));
        assert!(
            enc.encode(&ImageBatch::zeros(0, 48, 84))
                .unwrap()
                .is_empty()
        );
    }

    /// The committed encoder on rendered low-fidelity cameras.
    #[test]
    fn matches_burn_with_the_committed_encoder() {
        use envsim::camera::CameraRig;
        use envsim::scene::SceneConfig;
        use renderer::{EnvView, Fidelity, Renderer, RendererConfig};
        let dir =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/perception/encoder");
        let mut enc = FrozenEncoder::load(&dir, &Device::flex()).unwrap();
        let d = enc.meta.dims;
        let rig = CameraRig::new(&envsim::camera::CameraRigConfig {
            width: d.cam_width as u32,
            height: d.cam_height as u32,
            ..Default::default()
        });
        let mut r = Renderer::new(&RendererConfig::default(), &rig).expect("a renderer adapter");
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let scenes: Vec<_> = (0..4)
            .map(|_| SceneConfig::default().generate(&mut rng))
            .collect();
        let views: Vec<EnvView> = scenes
            .iter()
            .enumerate()
            .map(|(i, scene)| EnvView {
                scene,
                pose: envsim::math::UavPose {
                    position: envsim::math::Vec3::new(0.3 * i as f32, -0.2, 1.0 + 0.3 * i as f32),
                    yaw: i as f32,
                },
                appearance_seed: i as u64,
            })
            .collect();
        let mut cams = ImageBatch::zeros(0, 0, 0);
        r.render_cameras_into(&views, Fidelity::Low, &mut cams)
            .unwrap();
        let e = rel_error(&mut enc, &cams);
        assert!(e <= REL_TOL, "relative error {e:e}");
    }
}
