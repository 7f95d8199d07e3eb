//! The MLP: its layer table (where each layer's weight and bias live in the flat parameter
//! vector), initialisation, and the forward and backward passes at every kernel level.

use rand::Rng;
use rand_distr::StandardNormal;

use super::activation::Activation;
use super::dispatch::kernel_dispatch;
use super::fused_heads::{
    fused_backward_heads, fused_backward_one_layer, fused_rows, sum_in_order,
};
use super::kernels::{linear_backward_input, linear_backward_params, linear_forward};
use super::scalar::{c, Scalar};
use super::workspace::Workspace;

/// One linear layer's place in the flat parameter vector.
#[derive(Clone, Debug, PartialEq)]
pub struct LayerInfo {
    pub name: String,
    pub in_dim: usize,
    pub out_dim: usize,
    pub weight_offset: usize,
    pub bias_offset: usize,
}

impl LayerInfo {
    /// Number of weight entries (`in_dim * out_dim`).
    pub fn weight_len(&self) -> usize {
        self.in_dim * self.out_dim
    }

    /// The stored (transposed, `[in][out]`) weight slice.
    pub fn weight<'a, T>(&self, params: &'a [T]) -> &'a [T] {
        &params[self.weight_offset..self.weight_offset + self.weight_len()]
    }

    /// The bias slice (`out_dim` values).
    pub fn bias<'a, T>(&self, params: &'a [T]) -> &'a [T] {
        &params[self.bias_offset..self.bias_offset + self.out_dim]
    }

    /// Mutable stored weight (`[in][out]`) and bias slices.
    pub fn weight_bias_mut<'a, T>(&self, params: &'a mut [T]) -> (&'a mut [T], &'a mut [T]) {
        debug_assert_eq!(self.bias_offset, self.weight_offset + self.weight_len());
        params[self.weight_offset..self.bias_offset + self.out_dim].split_at_mut(self.weight_len())
    }

    /// The weight in the usual row-major `[out, in]` order.
    pub fn weight_out_in<T: Scalar>(&self, params: &[T]) -> Vec<T> {
        let w = self.weight(params);
        let mut res = vec![T::zero(); self.weight_len()];
        for (o, row) in res.chunks_exact_mut(self.in_dim).enumerate() {
            for (i, r) in row.iter_mut().enumerate() {
                *r = w[i * self.out_dim + o];
            }
        }
        res
    }

    /// Inverse of [`LayerInfo::weight_out_in`]: writes a row-major `[out, in]`
    /// weight into the (transposed) parameter storage.
    pub fn set_weight_out_in<T: Copy>(&self, params: &mut [T], w_out_in: &[T]) {
        assert_eq!(
            w_out_in.len(),
            self.weight_len(),
            "weight of layer {}",
            self.name
        );
        let (w, _) = self.weight_bias_mut(params);
        for (o, row) in w_out_in.chunks_exact(self.in_dim).enumerate() {
            for (i, &v) in row.iter().enumerate() {
                w[i * self.out_dim + o] = v;
            }
        }
    }
}

/// A multilayer perceptron: hidden trunk layers named "hidden0", "hidden1",
/// … each followed by the activation, then one or more linear heads (no
/// activation) reading the last hidden layer (or the input if there is no
/// hidden layer).
///
/// Parameters are ordered layer by layer (hidden layers, then heads in the
/// given order), each as weight (transposed) followed by bias.
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    input: usize,
    hidden: Vec<usize>,
    activation: Activation,
    heads: Vec<(String, usize)>,
    layers: Vec<LayerInfo>,
    param_count: usize,
}

impl Mlp {
    /// Builds the layer table. Panics on a zero size or when `heads` is empty.
    pub fn new(
        input: usize,
        hidden: &[usize],
        activation: Activation,
        heads: &[(&str, usize)],
    ) -> Mlp {
        assert!(input > 0, "input dimension must be positive");
        assert!(
            hidden.iter().all(|&h| h > 0),
            "hidden sizes must be positive"
        );
        assert!(!heads.is_empty(), "an Mlp needs at least one head");
        assert!(
            heads.iter().all(|&(_, d)| d > 0),
            "head sizes must be positive"
        );
        let mut layers = Vec::with_capacity(hidden.len() + heads.len());
        let mut offset = 0;
        let mut push = |name: String, in_dim: usize, out_dim: usize| {
            let weight_offset = offset;
            let bias_offset = weight_offset + in_dim * out_dim;
            offset = bias_offset + out_dim;
            layers.push(LayerInfo {
                name,
                in_dim,
                out_dim,
                weight_offset,
                bias_offset,
            });
        };
        let mut prev = input;
        for (l, &h) in hidden.iter().enumerate() {
            push(format!("hidden{l}"), prev, h);
            prev = h;
        }
        for &(name, d) in heads {
            push(name.to_string(), prev, d);
        }
        Mlp {
            input,
            hidden: hidden.to_vec(),
            activation,
            heads: heads.iter().map(|&(n, d)| (n.to_string(), d)).collect(),
            layers,
            param_count: offset,
        }
    }

    /// All linear layers: hidden layers first, then heads.
    pub fn layers(&self) -> &[LayerInfo] {
        &self.layers
    }

    /// The layer with the given name.
    pub fn layer(&self, name: &str) -> Option<&LayerInfo> {
        self.layers.iter().find(|l| l.name == name)
    }

    /// The layer of head `head`.
    pub fn head_layer(&self, head: usize) -> &LayerInfo {
        &self.layers[self.hidden.len() + head]
    }

    /// Total number of parameters.
    pub fn param_count(&self) -> usize {
        self.param_count
    }

    pub fn input_dim(&self) -> usize {
        self.input
    }

    pub fn hidden(&self) -> &[usize] {
        &self.hidden
    }

    pub fn activation(&self) -> Activation {
        self.activation
    }

    /// Head names and output sizes.
    pub fn heads(&self) -> &[(String, usize)] {
        &self.heads
    }

    /// Weights N(0, std²) (the original code uses TF `random_normal_initializer(0, 0.1)`),
    /// biases zero (the `tf.layers.dense` default).
    pub fn init_params<T: Scalar, R: Rng + ?Sized>(&self, rng: &mut R, std: f64) -> Vec<T> {
        let mut params = vec![T::zero(); self.param_count];
        for layer in &self.layers {
            let (w, _) = layer.weight_bias_mut(&mut params);
            for v in w {
                let z: f64 = rng.sample(StandardNormal);
                *v = c(z * std);
            }
        }
        params
    }

    kernel_dispatch! {
        /// Forward a batch of `n` inputs (row-major `[n][input]`); outputs are read
        /// with [`Mlp::head_output`], and cached for [`Mlp::backward`].
        pub fn forward / forward_avx2 / forward_fma / forward_impl <T: Scalar>
            (&self, params: &[T], inputs: &[T], n: usize, ws: &mut Workspace<T>)
    }

    kernel_dispatch! {
        /// Forwards one input into row `row` of a workspace sized by [`Workspace::set_batch`];
        /// the other rows are left as they are. Row for row the same numbers as [`Mlp::forward`].
        pub fn forward_row / forward_row_avx2 / forward_row_fma / forward_row_impl <T: Scalar>
            (&self, params: &[T], input: &[T], row: usize, ws: &mut Workspace<T>)
    }

    kernel_dispatch! {
        /// Forwards `m` inputs (row-major `[m][input]`) into rows `first..first + m` of a
        /// workspace sized by [`Workspace::set_batch`]; the other rows are left as they are.
        /// The acting pass of a worker with several environments: one small matrix product per
        /// layer instead of `m` vector products. Row for row the same numbers as
        /// [`Mlp::forward`] and [`Mlp::forward_row`] (each output's terms in the same order).
        pub fn forward_rows / forward_rows_avx2 / forward_rows_fma / forward_rows_impl <T: Scalar>
            (&self, params: &[T], inputs: &[T], first: usize, m: usize, ws: &mut Workspace<T>)
    }

    #[inline(always)]
    fn forward_row_impl<T: Scalar, const F: bool>(
        &self,
        params: &[T],
        input: &[T],
        row: usize,
        ws: &mut Workspace<T>,
    ) {
        self.forward_rows_impl::<T, F>(params, input, row, 1, ws);
    }

    #[inline(always)]
    fn forward_rows_impl<T: Scalar, const F: bool>(
        &self,
        params: &[T],
        inputs: &[T],
        first: usize,
        m: usize,
        ws: &mut Workspace<T>,
    ) {
        assert_eq!(params.len(), self.param_count, "parameter count");
        assert_eq!(
            inputs.len(),
            m * self.input,
            "inputs must be [m][input_dim]"
        );
        ws.check(self);
        assert!(
            first + m <= ws.n,
            "rows {first}..{} of a workspace of {} rows",
            first + m,
            ws.n
        );
        let rows = |d: usize| first * d..(first + m) * d;
        let ni = self.input;
        ws.input[rows(ni)].copy_from_slice(inputs);
        let nh = self.hidden.len();
        let Workspace {
            input: inp,
            z,
            a,
            out,
            ..
        } = ws;
        // The fma level fuses the last hidden layer with one-output heads (`fused_heads`).
        let fused = if F { self.fused_heads() } else { 0 };
        let plain = if fused > 0 { nh - 1 } else { nh };
        for l in 0..plain {
            let li = &self.layers[l];
            let (prev, rest) = a.split_at_mut(l);
            let x: &[T] = if l == 0 {
                &inp[rows(ni)]
            } else {
                &prev[l - 1][rows(li.in_dim)]
            };
            let zr = &mut z[l][rows(li.out_dim)];
            linear_forward::<T, F>(
                li.weight(params),
                li.bias(params),
                x,
                zr,
                li.in_dim,
                li.out_dim,
            );
            self.activation
                .apply_slice::<T, F>(zr, &mut rest[0][rows(li.out_dim)]);
        }
        if fused > 0 {
            let l = nh - 1;
            let li = &self.layers[l];
            let (prev, rest) = a.split_at_mut(l);
            let x: &[T] = if l == 0 {
                &inp[rows(ni)]
            } else {
                &prev[l - 1][rows(li.in_dim)]
            };
            let (w, b) = (li.weight(params), li.bias(params));
            let (zl, al) = (&mut z[l][rows(li.out_dim)], &mut rest[0][rows(li.out_dim)]);
            let head = |k: usize| {
                let h = &self.layers[nh + k];
                (h.weight(params), h.bias(params)[0])
            };
            match (fused, self.activation) {
                (1, act) => {
                    let (w0, b0) = head(0);
                    let y0 = &mut out[0][first..first + m];
                    fused_rows::<T, 1>(w, b, x, li.in_dim, m, zl, al, [w0], act, |r, d| {
                        y0[r] = b0 + d[0];
                    });
                }
                (_, act) => {
                    let ((w0, b0), (w1, b1)) = (head(0), head(1));
                    let (o0, o1) = out.split_at_mut(1);
                    let (y0, y1) = (&mut o0[0][first..first + m], &mut o1[0][first..first + m]);
                    fused_rows::<T, 2>(w, b, x, li.in_dim, m, zl, al, [w0, w1], act, |r, d| {
                        y0[r] = b0 + d[0];
                        y1[r] = b1 + d[1];
                    });
                }
            }
            return;
        }
        let x: &[T] = if nh == 0 {
            &inp[rows(ni)]
        } else {
            &a[nh - 1][rows(self.hidden[nh - 1])]
        };
        for (k, y) in out.iter_mut().enumerate() {
            let li = &self.layers[nh + k];
            linear_forward::<T, F>(
                li.weight(params),
                li.bias(params),
                x,
                &mut y[rows(li.out_dim)],
                li.in_dim,
                li.out_dim,
            );
        }
    }

    /// The number of heads the fused kernels of the `fma` level serve, 0 if they do not apply:
    /// at least one hidden layer and one or two heads of one output each (the pendulum's actor,
    /// μ and σ, and critic, V).
    #[inline(always)]
    fn fused_heads(&self) -> usize {
        let k = self.heads.len();
        if !self.hidden.is_empty() && k <= 2 && self.heads.iter().all(|h| h.1 == 1) {
            k
        } else {
            0
        }
    }

    #[inline(always)]
    fn forward_impl<T: Scalar, const F: bool>(
        &self,
        params: &[T],
        inputs: &[T],
        n: usize,
        ws: &mut Workspace<T>,
    ) {
        assert_eq!(
            inputs.len(),
            n * self.input,
            "inputs must be [n][input_dim]"
        );
        ws.check(self);
        ws.prepare(n);
        // The batch is rows 0..n: row for row the same code, so the same numbers, as acting.
        self.forward_rows_impl::<T, F>(params, inputs, 0, n, ws);
    }

    /// Output of head `head` from the last forward pass, `[n][head_dim]`.
    pub fn head_output<'a, T: Scalar>(&self, ws: &'a Workspace<T>, head: usize) -> &'a [T] {
        &ws.out[head]
    }

    kernel_dispatch! {
        /// Backward from d(loss)/d(head outputs) (one slice per head, each
        /// `[n][head_dim]`); ACCUMULATES (`+=`) into `grads` (length
        /// `param_count`). Uses the cache from the last forward pass.
        pub fn backward / backward_avx2 / backward_fma / backward_impl <T: Scalar>
            (&self, params: &[T], ws: &mut Workspace<T>, d_heads: &[&[T]], grads: &mut [T])
    }

    #[inline(always)]
    fn backward_impl<T: Scalar, const F: bool>(
        &self,
        params: &[T],
        ws: &mut Workspace<T>,
        d_heads: &[&[T]],
        grads: &mut [T],
    ) {
        assert_eq!(params.len(), self.param_count, "parameter count");
        assert_eq!(grads.len(), self.param_count, "gradient length");
        assert_eq!(
            d_heads.len(),
            self.heads.len(),
            "one gradient slice per head"
        );
        ws.check(self);
        let n = ws.n;
        let nh = self.hidden.len();
        let Workspace {
            input, z, a, delta, ..
        } = ws;
        // The fma level fuses the heads' backward pass with the last hidden layer's delta.
        let fused = if F { self.fused_heads() } else { 0 };
        if fused > 0 {
            let l = nh - 1;
            let h = self.hidden[l];
            for (k, d) in d_heads.iter().enumerate() {
                assert_eq!(d.len(), n, "gradient of head {}", self.layers[nh + k].name);
            }
            let hw = |k: usize| self.layers[nh + k].weight(params);
            let act = self.activation;
            // One hidden layer (the pendulum's networks): the whole pass in one kernel.
            if nh == 1 {
                let (g_hidden, g_heads) = grads.split_at_mut(self.layers[nh].weight_offset);
                if fused_backward_one_layer(
                    self.input, h, fused, g_hidden, g_heads, hw, d_heads, input, &z[0], &a[0], act,
                ) {
                    return;
                }
            }
            // Head k's weight and bias are `h + 1` values, the heads one after the other.
            let g_heads = &mut grads[self.layers[nh].weight_offset..];
            if fused == 1 {
                let (gw0, gb0) = g_heads[..h + 1].split_at_mut(h);
                gb0[0] = gb0[0] + sum_in_order(d_heads[0]);
                fused_backward_heads::<T, 1>(
                    [gw0],
                    [hw(0)],
                    [d_heads[0]],
                    &a[l],
                    &z[l],
                    &mut delta[l],
                    act,
                );
            } else {
                let (g0, g1) = g_heads[..2 * (h + 1)].split_at_mut(h + 1);
                let (gw0, gb0) = g0.split_at_mut(h);
                let (gw1, gb1) = g1.split_at_mut(h);
                gb0[0] = gb0[0] + sum_in_order(d_heads[0]);
                gb1[0] = gb1[0] + sum_in_order(d_heads[1]);
                fused_backward_heads::<T, 2>(
                    [gw0, gw1],
                    [hw(0), hw(1)],
                    [d_heads[0], d_heads[1]],
                    &a[l],
                    &z[l],
                    &mut delta[l],
                    act,
                );
            }
        } else {
            if nh > 0 {
                delta[nh - 1].fill(T::zero());
            }
            for (k, &d) in d_heads.iter().enumerate() {
                let li = &self.layers[nh + k];
                assert_eq!(d.len(), n * li.out_dim, "gradient of head {}", li.name);
                let x: &[T] = if nh == 0 { input } else { &a[nh - 1] };
                let (gw, gb) = li.weight_bias_mut(grads);
                linear_backward_params::<T, F>(gw, gb, x, d, li.in_dim, li.out_dim);
                if nh > 0 {
                    linear_backward_input::<T, F>(
                        li.weight(params),
                        d,
                        &mut delta[nh - 1],
                        li.in_dim,
                        li.out_dim,
                    );
                }
            }
        }
        for l in (0..nh).rev() {
            let li = &self.layers[l];
            let (lo, hi) = delta.split_at_mut(l);
            let d = &mut hi[0];
            if !(fused > 0 && l == nh - 1) {
                self.activation.mul_derivative_slice(&z[l], &a[l], d);
            }
            let x: &[T] = if l == 0 { input } else { &a[l - 1] };
            let (gw, gb) = li.weight_bias_mut(grads);
            linear_backward_params::<T, F>(gw, gb, x, d, li.in_dim, li.out_dim);
            if l > 0 {
                let dx = &mut lo[l - 1];
                dx.fill(T::zero());
                linear_backward_input::<T, F>(li.weight(params), d, dx, li.in_dim, li.out_dim);
            }
        }
    }
}

/// The parts of [`Workspace`] that read an [`Mlp`]'s shape.
impl<T: Scalar> Workspace<T> {
    pub fn new(mlp: &Mlp) -> Self {
        let nh = mlp.hidden.len();
        let nk = mlp.heads.len();
        Workspace {
            n: 0,
            input_dim: mlp.input,
            hidden: mlp.hidden.clone(),
            head_dims: mlp.heads.iter().map(|h| h.1).collect(),
            input: Vec::new(),
            z: vec![Vec::new(); nh],
            a: vec![Vec::new(); nh],
            delta: vec![Vec::new(); nh],
            out: vec![Vec::new(); nk],
            dhead: vec![Vec::new(); nk],
        }
    }

    /// Sizes the workspace for a batch of `n` rows to be filled by [`Mlp::forward_row`].
    /// Growing zero-fills the new space; keeping the size costs nothing.
    pub fn set_batch(&mut self, mlp: &Mlp, n: usize) {
        self.check(mlp);
        self.prepare(n);
    }

    fn check(&self, mlp: &Mlp) {
        debug_assert!(
            self.input_dim == mlp.input
                && self.hidden == mlp.hidden
                && self.head_dims.len() == mlp.heads.len()
                && self
                    .head_dims
                    .iter()
                    .zip(&mlp.heads)
                    .all(|(a, b)| *a == b.1),
            "workspace built for a different network"
        );
    }
}
