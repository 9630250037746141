//! A multilayer perceptron with ReLU hidden layers, a linear output layer, hand-written
//! backward pass, and optional per-task gains and biases (eq. 3.13).
//!
//! Layer `l` maps `x` (width `in_l`) to `y = act(g^c ⊙ (b^c + W x))`:
//! - `W` (`out_l × in_l`, row-major) is shared between tasks and lives in [`Mlp::params`], the
//!   flat vector that a Benna-Fusi chain or an optimiser acts on;
//! - without tasks (`n_tasks = 0`) the bias `b` is shared too (it follows `W` in `params`) and
//!   there is no gain;
//! - with `n_tasks ≥ 1`, every task `c` has its own gain `g^c` and bias `b^c` per layer, in
//!   [`Mlp::task_params`] (eq. 3.13: `y_i = g_i^c (b_i^c + Σ_j W_ij x_j)`), gains starting at 1.
//!
//! Initialisation follows PyTorch's `nn.Linear` (`W`, `b` ~ U(−1/√in, 1/√in)), so results
//! compare with PyTorch code; [`Mlp::init_normal`] is the thesis author's alternative. Batches are row-major `batch × width` slices. Forward passes
//! write into a [`Workspace`] (reused, so steady-state training and acting allocate nothing);
//! a batch of one uses plain matrix-vector loops (as do the rows of [`Mlp::forward_rows`]),
//! larger batches the `gemm` crate.

use rand::Rng as _;
use rand_distr::{Distribution, StandardNormal};

use crate::rng::Rng;

/// Where one layer's parameters sit in the flat vectors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Layer {
    n_in: usize,
    n_out: usize,
    /// Offset of `W` in `params`.
    w: usize,
    /// Offset of the shared bias in `params` (no tasks only).
    b: usize,
    /// Offset of this layer's gain and bias within one task's block of `task_params`.
    task: usize,
}

/// The network (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    sizes: Vec<usize>,
    n_tasks: usize,
    layers: Vec<Layer>,
    params: Vec<f32>,
    grads: Vec<f32>,
    task_params: Vec<f32>,
    task_grads: Vec<f32>,
    /// Length of one task's block in `task_params`.
    task_block: usize,
}

/// Per-forward buffers: each layer's input and its pre-gain value, for the backward pass.
#[derive(Debug, Clone, Default)]
pub struct Workspace {
    batch: usize,
    /// `acts[l]`: input of layer l (`acts[0]` is the network input); `acts[L]` the output.
    acts: Vec<Vec<f32>>,
    /// `z[l] = b + W x` of layer l (needed for the gain gradient; kept by networks with task
    /// gains only).
    z: Vec<Vec<f32>>,
    /// Gradient buffers for the backward pass.
    delta: Vec<f32>,
    delta_next: Vec<f32>,
    /// Whether `delta` holds the input gradient (after [`Mlp::input_grad`]).
    has_input_grad: bool,
}

impl Workspace {
    /// The output of the last forward pass (`batch × out`).
    pub fn output(&self) -> &[f32] {
        self.acts.last().map(Vec::as_slice).unwrap_or(&[])
    }

    /// The input gradient left by the last [`Mlp::input_grad`] (`batch × in`). Panics after a
    /// forward or a [`Mlp::backward`], which does not compute it.
    pub fn input_grad(&self) -> &[f32] {
        assert!(
            self.has_input_grad,
            "Workspace::input_grad needs a preceding Mlp::input_grad"
        );
        &self.delta
    }
}

/// The gradient buffers a backward pass writes into.
struct Grads<'a> {
    params: &'a mut Vec<f32>,
    task: &'a mut Vec<f32>,
    /// Overwrite instead of accumulate ([`Mlp::backward_fresh`]).
    fresh: bool,
}

impl Mlp {
    /// A network with layer widths `sizes` (`[in, hidden.., out]`), `n_tasks` sets of task
    /// gains and biases (0 for none), initialised from `rng`.
    pub fn new(sizes: &[usize], n_tasks: usize, rng: &mut Rng) -> Self {
        assert!(
            sizes.len() >= 2,
            "an MLP needs an input and an output width"
        );
        assert!(
            sizes.iter().all(|&s| s > 0),
            "layer widths must be positive"
        );
        let mut layers = Vec::new();
        let (mut p, mut t) = (0, 0);
        for w in sizes.windows(2) {
            let (n_in, n_out) = (w[0], w[1]);
            let layer = Layer {
                n_in,
                n_out,
                w: p,
                b: p + n_in * n_out,
                task: t,
            };
            p += n_in * n_out + if n_tasks == 0 { n_out } else { 0 };
            t += 2 * n_out;
            layers.push(layer);
        }
        let task_block = if n_tasks == 0 { 0 } else { t };
        let mut net = Self {
            sizes: sizes.to_vec(),
            n_tasks,
            layers,
            params: vec![0.0; p],
            grads: vec![0.0; p],
            task_params: vec![0.0; task_block * n_tasks],
            task_grads: vec![0.0; task_block * n_tasks],
            task_block,
        };
        for l in net.layers.clone() {
            let bound = 1.0 / (l.n_in as f32).sqrt();
            for v in &mut net.params[l.w..l.w + l.n_in * l.n_out] {
                *v = rng.random_range(-bound..bound);
            }
            if n_tasks == 0 {
                for v in &mut net.params[l.b..l.b + l.n_out] {
                    *v = rng.random_range(-bound..bound);
                }
            }
            for c in 0..n_tasks {
                let base = c * task_block + l.task;
                net.task_params[base..base + l.n_out].fill(1.0);
                for v in &mut net.task_params[base + l.n_out..base + 2 * l.n_out] {
                    *v = rng.random_range(-bound..bound);
                }
            }
        }
        net
    }

    /// Re-initialise as the thesis author's TensorFlow code does: every weight
    /// `N(0, 1/in)` (s.d. `1/√in`), every bias 0 (shared or task-specific), every task gain 1.
    pub fn init_normal(&mut self, rng: &mut Rng) {
        for l in self.layers.clone() {
            let sd = 1.0 / (l.n_in as f32).sqrt();
            for v in &mut self.params[l.w..l.w + l.n_in * l.n_out] {
                let z: f32 = StandardNormal.sample(rng);
                *v = sd * z;
            }
            if self.n_tasks == 0 {
                self.params[l.b..l.b + l.n_out].fill(0.0);
            }
            for c in 0..self.n_tasks {
                let base = c * self.task_block + l.task;
                self.task_params[base..base + l.n_out].fill(1.0);
                self.task_params[base + l.n_out..base + 2 * l.n_out].fill(0.0);
            }
        }
    }

    /// Layer widths `[in, hidden.., out]`.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    /// Input width.
    pub fn n_in(&self) -> usize {
        self.sizes[0]
    }

    /// Output width.
    pub fn n_out(&self) -> usize {
        *self.sizes.last().expect("non-empty")
    }

    /// Number of task-specific gain/bias sets (0: none).
    pub fn n_tasks(&self) -> usize {
        self.n_tasks
    }

    /// The shared parameters (weights, and biases when there are no tasks).
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// The shared parameters, mutable.
    pub fn params_mut(&mut self) -> &mut [f32] {
        &mut self.params
    }

    /// Gradients of the shared parameters (accumulated by [`Mlp::backward`]).
    pub fn grads(&self) -> &[f32] {
        &self.grads
    }

    /// Gradients of the shared parameters, mutable (e.g. to clip them by their norm).
    pub fn grads_mut(&mut self) -> &mut [f32] {
        &mut self.grads
    }

    /// Layer `l`'s weight matrix (`out × in`, row-major) and shared bias, mutable, for a
    /// network without tasks (e.g. for another initialisation, [`crate::nn::init`]).
    pub fn layer_mut(&mut self, l: usize) -> (&mut [f32], &mut [f32]) {
        assert_eq!(self.n_tasks, 0, "layer_mut is for networks without tasks");
        let layer = self.layers[l];
        let (w, b) =
            self.params[layer.w..layer.b + layer.n_out].split_at_mut(layer.n_in * layer.n_out);
        (w, b)
    }

    /// Shared parameters and their gradients together (for an optimiser step).
    pub fn params_and_grads(&mut self) -> (&mut [f32], &[f32]) {
        (&mut self.params, &self.grads)
    }

    /// The task-specific gains and biases of every task.
    pub fn task_params(&self) -> &[f32] {
        &self.task_params
    }

    /// The task-specific parameters, mutable.
    pub fn task_params_mut(&mut self) -> &mut [f32] {
        &mut self.task_params
    }

    /// Task parameters and their gradients together (for an optimiser step).
    pub fn task_params_and_grads(&mut self) -> (&mut [f32], &[f32]) {
        (&mut self.task_params, &self.task_grads)
    }

    /// Gradients of the task-specific parameters.
    pub fn task_grads(&self) -> &[f32] {
        &self.task_grads
    }

    /// Zero all gradients.
    pub fn zero_grad(&mut self) {
        self.grads.fill(0.0);
        self.task_grads.fill(0.0);
    }

    /// Forward a batch `x` (`batch × in`) for task `task` (ignored without tasks); the output
    /// (`batch × out`) is returned and kept in `ws` for [`Mlp::backward`].
    pub fn forward<'w>(
        &self,
        x: &[f32],
        batch: usize,
        task: usize,
        ws: &'w mut Workspace,
    ) -> &'w [f32] {
        self.forward_with(x, batch, task, ws, batch == 1)
    }

    /// [`Mlp::forward`] with each row of `x` computed as a batch of one, so the output is
    /// bit-identical to `batch` separate forwards; rows go through the matrix-vector loops
    /// two at a time, reading each weight once per pair. For a few rows (a single-sample
    /// update's two target-network inputs, `s′` and `s`) this is cheaper than gemm and than
    /// two passes over the weights.
    pub fn forward_rows<'w>(
        &self,
        x: &[f32],
        batch: usize,
        task: usize,
        ws: &'w mut Workspace,
    ) -> &'w [f32] {
        self.forward_with(x, batch, task, ws, true)
    }

    fn forward_with<'w>(
        &self,
        x: &[f32],
        batch: usize,
        task: usize,
        ws: &'w mut Workspace,
        rowwise: bool,
    ) -> &'w [f32] {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            unsafe { self.forward_avx2(x, batch, task, ws, rowwise) };
            return ws.output();
        }
        self.forward_impl(x, batch, task, ws, rowwise);
        ws.output()
    }

    /// [`Self::forward_impl`] compiled for AVX2: the same operations (no fused
    /// multiply-adds), so the same results as the portable build, 8 lanes at a time — the
    /// batch-1 loops of acting and single-sample training are vectorised loops, not gemm.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn forward_avx2(
        &self,
        x: &[f32],
        batch: usize,
        task: usize,
        ws: &mut Workspace,
        rowwise: bool,
    ) {
        self.forward_impl(x, batch, task, ws, rowwise);
    }

    #[inline(always)]
    fn forward_impl(
        &self,
        x: &[f32],
        batch: usize,
        task: usize,
        ws: &mut Workspace,
        rowwise: bool,
    ) {
        assert_eq!(x.len(), batch * self.n_in(), "input must be batch × in");
        assert!(
            self.n_tasks == 0 || task < self.n_tasks,
            "task {task} out of range"
        );
        self.prepare(ws, batch);
        ws.acts[0].copy_from_slice(x);
        let last = self.layers.len() - 1;
        for (li, l) in self.layers.iter().enumerate() {
            let (before, after) = ws.acts.split_at_mut(li + 1);
            let input = &before[li];
            let out = &mut after[0];
            let w = &self.params[l.w..l.w + l.n_in * l.n_out];
            if self.n_tasks == 0 {
                // y = relu(b + W x): the bias first, the product accumulated onto it, the
                // ReLU in place (no z is kept: the backward pass needs only y).
                let b = &self.params[l.b..l.b + l.n_out];
                if rowwise {
                    matvec_rows(w, input, out, l.n_out, l.n_in);
                    for row in out.chunks_exact_mut(l.n_out) {
                        for (v, bi) in row.iter_mut().zip(b) {
                            *v += bi;
                        }
                    }
                } else {
                    for row in out.chunks_exact_mut(l.n_out) {
                        row.copy_from_slice(b);
                    }
                    gemm_xwt(input, w, out, batch, l.n_in, l.n_out, true);
                }
                if li < last {
                    for v in out.iter_mut() {
                        *v = v.max(0.0);
                    }
                }
            } else {
                // z = W x; y = g (z + b), ReLU'd (z is kept for the gain gradient).
                let z = &mut ws.z[li];
                if rowwise {
                    matvec_rows(w, input, z, l.n_out, l.n_in);
                } else {
                    gemm_xwt(input, w, z, batch, l.n_in, l.n_out, false);
                }
                let base = task * self.task_block + l.task;
                let g = &self.task_params[base..base + l.n_out];
                let b = &self.task_params[base + l.n_out..base + 2 * l.n_out];
                for (zrow, orow) in z
                    .chunks_exact_mut(l.n_out)
                    .zip(out.chunks_exact_mut(l.n_out))
                {
                    for i in 0..l.n_out {
                        zrow[i] += b[i];
                        let y = g[i] * zrow[i];
                        orow[i] = if li < last { y.max(0.0) } else { y };
                    }
                }
            }
        }
    }

    /// Backward pass for the last forward in `ws`: given `d_out = ∂L/∂output`
    /// (`batch × out`), accumulate `∂L/∂params` (and task params of `task`) into the
    /// gradients. The gradient with respect to the input is not computed (the first layer's
    /// `δ W` is skipped); [`Mlp::input_grad`] gives it.
    pub fn backward(&mut self, d_out: &[f32], task: usize, ws: &mut Workspace) {
        self.backward_into(d_out, task, ws, false);
    }

    /// [`Mlp::zero_grad`] then [`Mlp::backward`] in one pass over the gradients: each is
    /// written instead of accumulated onto a zero (the same numbers, up to the sign of a zero
    /// gradient, which no optimiser step sees). A single-sample update's gradient is as large
    /// as the network, so this saves two of its passes over memory.
    pub fn backward_fresh(&mut self, d_out: &[f32], task: usize, ws: &mut Workspace) {
        self.backward_into(d_out, task, ws, true);
    }

    fn backward_into(&mut self, d_out: &[f32], task: usize, ws: &mut Workspace, fresh: bool) {
        let mut grads = std::mem::take(&mut self.grads);
        let mut task_grads = std::mem::take(&mut self.task_grads);
        if fresh {
            task_grads.fill(0.0);
        }
        let g = Grads {
            params: &mut grads,
            task: &mut task_grads,
            fresh,
        };
        self.backward_impl(d_out, task, ws, Some(g));
        self.grads = grads;
        self.task_grads = task_grads;
    }

    /// A single sample's [`Mlp::backward_fresh`] and an Adam step of the shared parameters
    /// on that gradient, tracked by `target` (the target network's shared parameters, rate
    /// `τ`) if given — fused into one pass over the weights: each weight's gradient `δ_o x_i`
    /// is computed inside the Adam update and never stored, and each row of `W` is read once
    /// for both its step and the backward product `δ W` (taken before the row moves). The
    /// same numbers as `backward_fresh`, [`Adam::step`](crate::nn::Adam::step) and
    /// [`soft_update`](crate::nn::soft_update). [`Mlp::grads`] is left stale, except for
    /// layers narrower than `FUSED_ROW_MIN` (128) inputs, whose gradients are stored and
    /// stepped as blocks. The task gains' and biases' gradients are written to
    /// [`Mlp::task_grads`] as by `backward_fresh`, for their own optimiser. Needs the last
    /// forward in `ws` to be a batch of one.
    pub fn backward_adam(
        &mut self,
        d_out: &[f32],
        task: usize,
        ws: &mut Workspace,
        adam: &mut crate::nn::Adam,
        target: Option<(&mut [f32], f32)>,
    ) {
        assert_eq!(ws.batch, 1, "backward_adam needs a batch of one");
        assert_eq!(d_out.len(), self.n_out(), "d_out must be 1 × out");
        assert_eq!(
            adam.m.len(),
            self.params.len(),
            "Adam state and parameters differ in length"
        );
        if let Some((t, _)) = &target {
            assert_eq!(
                t.len(),
                self.params.len(),
                "target and parameters differ in length"
            );
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            unsafe { self.backward_adam_avx2(d_out, task, ws, adam, target) };
            return;
        }
        self.backward_adam_body(d_out, task, ws, adam, target);
    }

    /// [`Self::backward_adam_body`] compiled for AVX2 (same operations, same results).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn backward_adam_avx2(
        &mut self,
        d_out: &[f32],
        task: usize,
        ws: &mut Workspace,
        adam: &mut crate::nn::Adam,
        target: Option<(&mut [f32], f32)>,
    ) {
        self.backward_adam_body(d_out, task, ws, adam, target);
    }

    #[inline(always)]
    fn backward_adam_body(
        &mut self,
        d_out: &[f32],
        task: usize,
        ws: &mut Workspace,
        adam: &mut crate::nn::Adam,
        mut target: Option<(&mut [f32], f32)>,
    ) {
        ws.delta.clear();
        ws.delta.extend_from_slice(d_out);
        ws.has_input_grad = false;
        let mut task_grads = std::mem::take(&mut self.task_grads);
        task_grads.fill(0.0);
        let mut step = adam.begin_step();
        for li in (0..self.layers.len()).rev() {
            let l = self.layers[li];
            self.through_activation(
                li,
                task,
                &mut ws.delta,
                &ws.acts[li + 1],
                &ws.z[li],
                Some(&mut task_grads),
            );
            let (delta, input) = (&ws.delta, &ws.acts[li]);
            if self.n_tasks == 0 {
                let r = l.b..l.b + l.n_out;
                step.dense(
                    r.start,
                    &mut self.params[r.clone()],
                    delta,
                    piece(&mut target, r),
                );
            }
            // ∂L/∂x = δ W, from each row before its step (the first layer's is not needed).
            let back = li > 0;
            if back {
                ws.delta_next.clear();
                ws.delta_next.resize(l.n_in, 0.0);
            }
            let back_through = |dx: &mut [f32], d: f32, row: &[f32]| {
                if back && d != 0.0 {
                    for (dx, &wi) in dx.iter_mut().zip(row) {
                        *dx += d * wi;
                    }
                }
            };
            if l.n_in >= FUSED_ROW_MIN {
                for (o, &d) in delta.iter().enumerate() {
                    let r = l.w + o * l.n_in..l.w + (o + 1) * l.n_in;
                    let row = &mut self.params[r.clone()];
                    back_through(&mut ws.delta_next, d, row);
                    step.outer_row(r.start, row, d, input, piece(&mut target, r));
                }
            } else {
                // Rows too short for a step each to pay (e.g. a 4-wide input layer): the
                // gradient is stored, and stepped as one block.
                let rows = l.w..l.w + l.n_in * l.n_out;
                let (w, gw) = (&self.params[rows.clone()], &mut self.grads[rows.clone()]);
                for ((&d, row), grow) in delta
                    .iter()
                    .zip(w.chunks_exact(l.n_in))
                    .zip(gw.chunks_exact_mut(l.n_in))
                {
                    back_through(&mut ws.delta_next, d, row);
                    for (g, &xi) in grow.iter_mut().zip(input.iter()) {
                        *g = d * xi;
                    }
                }
                let (w, gw) = (&mut self.params[rows.clone()], &self.grads[rows.clone()]);
                step.dense(rows.start, w, gw, piece(&mut target, rows));
            }
            if back {
                std::mem::swap(&mut ws.delta, &mut ws.delta_next);
            }
        }
        self.task_grads = task_grads;
    }

    /// `∂L/∂input` only, for the last forward in `ws` (parameter gradients untouched) — e.g.
    /// `∂Q/∂a` for an actor's loss. The result is in [`Workspace::input_grad`].
    pub fn input_grad(&self, d_out: &[f32], task: usize, ws: &mut Workspace) {
        self.backward_impl(d_out, task, ws, None);
    }

    fn backward_impl(
        &self,
        d_out: &[f32],
        task: usize,
        ws: &mut Workspace,
        grads: Option<Grads<'_>>,
    ) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            unsafe { self.backward_avx2(d_out, task, ws, grads) };
            return;
        }
        self.backward_body(d_out, task, ws, grads);
    }

    /// [`Self::backward_body`] compiled for AVX2 (same operations, same results).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn backward_avx2(
        &self,
        d_out: &[f32],
        task: usize,
        ws: &mut Workspace,
        grads: Option<Grads<'_>>,
    ) {
        self.backward_body(d_out, task, ws, grads);
    }

    #[inline(always)]
    fn backward_body(
        &self,
        d_out: &[f32],
        task: usize,
        ws: &mut Workspace,
        mut grads: Option<Grads<'_>>,
    ) {
        let batch = ws.batch;
        assert_eq!(
            d_out.len(),
            batch * self.n_out(),
            "d_out must be batch × out"
        );
        ws.delta.clear();
        ws.delta.extend_from_slice(d_out);
        ws.has_input_grad = grads.is_none();
        for li in (0..self.layers.len()).rev() {
            let l = self.layers[li];
            let input = &ws.acts[li];
            let output = &ws.acts[li + 1];
            let delta = &mut ws.delta;
            let tg = grads.as_mut().map(|g| g.task.as_mut_slice());
            self.through_activation(li, task, delta, output, &ws.z[li], tg);
            if let Some(Grads {
                params: pg, fresh, ..
            }) = grads.as_mut()
            {
                let fresh = *fresh;
                if self.n_tasks == 0 {
                    let gb = &mut pg[l.b..l.b + l.n_out];
                    if fresh {
                        gb.fill(0.0);
                    }
                    for drow in delta.chunks_exact(l.n_out) {
                        for (g, d) in gb.iter_mut().zip(drow) {
                            *g += d;
                        }
                    }
                }
                // ∂L/∂W += δᵀ x (`fresh`: ∂L/∂W = δᵀ x)
                let gw = &mut pg[l.w..l.w + l.n_in * l.n_out];
                if batch == 1 {
                    for (&d, grow) in delta.iter().zip(gw.chunks_exact_mut(l.n_in)) {
                        if d == 0.0 {
                            if fresh {
                                grow.fill(0.0);
                            }
                        } else if fresh {
                            for (g, &xi) in grow.iter_mut().zip(input.iter()) {
                                *g = d * xi;
                            }
                        } else {
                            for (g, &xi) in grow.iter_mut().zip(input.iter()) {
                                *g += d * xi;
                            }
                        }
                    }
                } else {
                    gemm_dtx(delta, input, gw, batch, l.n_out, l.n_in, !fresh);
                }
            }
            if li == 0 && !ws.has_input_grad {
                break;
            }
            // ∂L/∂x = δ W (gemm overwrites `delta_next`; the batch-1 loop accumulates into 0s)
            let w = &self.params[l.w..l.w + l.n_in * l.n_out];
            ws.delta_next.resize(batch * l.n_in, 0.0);
            if batch == 1 {
                ws.delta_next.fill(0.0);
                for (o, &d) in delta.iter().enumerate() {
                    if d != 0.0 {
                        for (dx, &wi) in ws
                            .delta_next
                            .iter_mut()
                            .zip(&w[o * l.n_in..(o + 1) * l.n_in])
                        {
                            *dx += d * wi;
                        }
                    }
                }
            } else {
                gemm_dw(delta, w, &mut ws.delta_next, batch, l.n_out, l.n_in);
            }
            std::mem::swap(&mut ws.delta, &mut ws.delta_next);
        }
    }

    /// Turns `δ = ∂L/∂y` of layer `li` (`output` its `y`, `z` its pre-gain value) into
    /// `∂L/∂(W x + b)`: zero where the ReLU clipped, then times the task gain, accumulating the
    /// gain's and bias' gradients into `tg` (`∂L/∂g = Σ δ z`, `∂L/∂b = Σ δ g`) if given.
    #[inline(always)]
    fn through_activation(
        &self,
        li: usize,
        task: usize,
        delta: &mut [f32],
        output: &[f32],
        z: &[f32],
        tg: Option<&mut [f32]>,
    ) {
        let l = self.layers[li];
        if li + 1 < self.layers.len() {
            for (d, &y) in delta.iter_mut().zip(output.iter()) {
                if y <= 0.0 {
                    *d = 0.0;
                }
            }
        }
        if self.n_tasks > 0 {
            let base = task * self.task_block + l.task;
            let g = &self.task_params[base..base + l.n_out];
            if let Some(tg) = tg {
                for (drow, zrow) in delta.chunks_exact(l.n_out).zip(z.chunks_exact(l.n_out)) {
                    for i in 0..l.n_out {
                        tg[base + i] += drow[i] * zrow[i];
                        tg[base + l.n_out + i] += drow[i] * g[i];
                    }
                }
            }
            for drow in delta.chunks_exact_mut(l.n_out) {
                for (d, gi) in drow.iter_mut().zip(g) {
                    *d *= gi;
                }
            }
        }
    }

    fn prepare(&self, ws: &mut Workspace, batch: usize) {
        ws.batch = batch;
        ws.has_input_grad = false;
        ws.acts.resize_with(self.sizes.len(), Vec::new);
        ws.z.resize_with(self.layers.len(), Vec::new);
        for (a, &s) in ws.acts.iter_mut().zip(&self.sizes) {
            a.resize(batch * s, 0.0);
        }
        if self.n_tasks > 0 {
            for (z, l) in ws.z.iter_mut().zip(&self.layers) {
                z.resize(batch * l.n_out, 0.0);
            }
        }
    }
}

/// The narrowest layer input for which [`Mlp::backward_adam`] steps each weight row as its
/// gradient is formed; narrower layers store their gradient and step it as one block, as the
/// per-row overhead would exceed the saved pass (measured: fusing the online agents' 4- and
/// 100-wide rows made their update ≈ 3 % slower; the 400-200 network's 400- and 200-wide rows
/// gain).
const FUSED_ROW_MIN: usize = 128;

/// The parameters `r` of an optional tracking target (see [`Mlp::backward_adam`]).
fn piece<'a>(
    target: &'a mut Option<(&mut [f32], f32)>,
    r: std::ops::Range<usize>,
) -> Option<(&'a mut [f32], f32)> {
    target.as_mut().map(|(t, tau)| (&mut t[r], *tau))
}

/// `Y = X Wᵀ` row by row for row-major `W` (`rows × cols`), `X` (`batch × cols`) and `Y`
/// (`batch × rows`): [`matvec`] per row of `X`, so every row is summed exactly as a batch of
/// one. (Reading `W` once for two rows of `X`, as the former `matvec2` did, measured slower
/// than two passes of [`matvec`]: `bench/README.md`.)
#[inline(always)]
fn matvec_rows(w: &[f32], x: &[f32], y: &mut [f32], rows: usize, cols: usize) {
    for (xr, yr) in x.chunks_exact(cols).zip(y.chunks_exact_mut(rows)) {
        matvec(w, xr, yr, rows, cols);
    }
}

/// `y = W x` for row-major `W` (`rows × cols`): [`dot`] per row, four rows at a time
/// ([`dot4`]) so that their additions overlap; each row's sum is still [`dot`]'s.
#[inline(always)]
fn matvec(w: &[f32], x: &[f32], y: &mut [f32], rows: usize, cols: usize) {
    debug_assert_eq!(w.len(), rows * cols);
    if cols < 16 {
        return matvec_narrow(w, x, y, cols);
    }
    let mut blocks = w.chunks_exact(4 * cols);
    let mut ys = y.chunks_exact_mut(4);
    for (block, yb) in (&mut blocks).zip(&mut ys) {
        let (r01, r23) = block.split_at(2 * cols);
        let (r0, r1) = r01.split_at(cols);
        let (r2, r3) = r23.split_at(cols);
        yb.copy_from_slice(&dot4([r0, r1, r2, r3], x));
    }
    for (yo, row) in ys
        .into_remainder()
        .iter_mut()
        .zip(blocks.remainder().chunks_exact(cols))
    {
        *yo = dot(row, x);
    }
}

/// [`matvec`] for rows narrower than one of [`dot`]'s chunks (the first layer's 4 inputs):
/// their sixteen partial sums are zeros, which add up to `+0.0`, so each row is `+0.0` plus
/// its products in order — [`dot`]'s result without its reduction, the acting forward's
/// largest cost for a 400-wide first layer.
#[inline(always)]
fn matvec_narrow(w: &[f32], x: &[f32], y: &mut [f32], cols: usize) {
    for (yo, row) in y.iter_mut().zip(w.chunks_exact(cols)) {
        *yo = dot_tail(0.0, row, x);
    }
}

/// `row · x` with sixteen partial sums over fixed-size chunks, so the reduction vectorises:
/// partial sum `k` adds the products `k, k + 16, k + 32, …` of the full chunks in turn, then
/// [`dot_finish`]. This order defines every batch-1 forward's results.
#[inline(always)]
fn dot(row: &[f32], x: &[f32]) -> f32 {
    let mut acc = [0.0f32; 16];
    for (rc, xc) in row.chunks_exact(16).zip(x.chunks_exact(16)) {
        for k in 0..16 {
            acc[k] += rc[k] * xc[k];
        }
    }
    dot_finish(&acc, row, x)
}

/// [`dot`] of four rows with `x` at once, each in [`dot`]'s order (so bit for bit its
/// result): one row's sixteen sums wait on their additions' latency, four rows' overlap
/// (`bench/README.md`). Written out for four named rows: in a standalone copy, the same loop
/// generic over the number of rows kept its accumulators in memory, and the former
/// two-vector `matvec2` compiled to 4-lane and scalar code (each 3–10× slower).
#[inline(always)]
fn dot4(rows: [&[f32]; 4], x: &[f32]) -> [f32; 4] {
    let [r0, r1, r2, r3] = rows;
    let (mut a0, mut a1, mut a2, mut a3) = ([0.0f32; 16], [0.0; 16], [0.0; 16], [0.0; 16]);
    for ((((c0, c1), c2), c3), xc) in r0
        .chunks_exact(16)
        .zip(r1.chunks_exact(16))
        .zip(r2.chunks_exact(16))
        .zip(r3.chunks_exact(16))
        .zip(x.chunks_exact(16))
    {
        for k in 0..16 {
            a0[k] += c0[k] * xc[k];
            a1[k] += c1[k] * xc[k];
            a2[k] += c2[k] * xc[k];
            a3[k] += c3[k] * xc[k];
        }
    }
    [
        dot_finish(&a0, r0, x),
        dot_finish(&a1, r1, x),
        dot_finish(&a2, r2, x),
        dot_finish(&a3, r3, x),
    ]
}

/// The end of [`dot`]: the partial sums added up, then the tail past the last full chunk.
#[inline(always)]
fn dot_finish(acc: &[f32; 16], row: &[f32], x: &[f32]) -> f32 {
    let tail = row.len() - row.len() % 16;
    dot_tail(acc.iter().sum(), &row[tail..], &x[tail..])
}

/// `s` plus each product `row[i] x[i]`, added one after another.
#[inline(always)]
fn dot_tail(mut s: f32, row: &[f32], x: &[f32]) -> f32 {
    for (r, xi) in row.iter().zip(x) {
        s += r * xi;
    }
    s
}

/// `C = A B` (`accumulate`: `C += A B`) for an `m × k` matrix `A` and a `k × n` matrix `B`
/// given by their row and column strides, into row-major `C` (`m × n`). One place picks the
/// gemm kernel: the `gemm` crate, single-threaded, with its AVX-512 kernels (`x86-v4`) chosen
/// at run time where the CPU has them. Measured against `matrixmultiply` 0.3 (AVX2/FMA only)
/// on this project's AVX-512 machine: 256³ 102 vs 79 GFLOP/s, 256×23×256 89 vs 73, and the
/// `n = 1` output layers 38 vs 3.6 GFLOP/s.
#[allow(clippy::too_many_arguments)]
#[inline]
fn sgemm(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    (rsa, csa): (usize, usize),
    b: &[f32],
    (rsb, csb): (usize, usize),
    accumulate: bool,
    c: &mut [f32],
) {
    debug_assert!(m == 0 || k == 0 || a.len() > (m - 1) * rsa + (k - 1) * csa);
    debug_assert!(k == 0 || n == 0 || b.len() > (k - 1) * rsb + (n - 1) * csb);
    debug_assert!(c.len() >= m * n);
    // SAFETY: the debug assertions above state the bounds every caller satisfies: the slices
    // hold every element these dimensions and strides address, and `c` does not alias them.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.as_ptr(),
            csa as isize,
            rsa as isize,
            b.as_ptr(),
            csb as isize,
            rsb as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// `Z = X Wᵀ` (`accumulate`: `Z += X Wᵀ`) with `X` (`m × k`), `W` (`n × k`), `Z` (`m × n`),
/// all row-major: the product of every batched forward pass, public so that benchmarks time
/// the very kernel the networks use (`benches/nn.rs`' matrix-multiply ceiling).
///
/// # Panics
/// In debug builds, if a slice is shorter than its dimensions need.
pub fn gemm_xwt(
    x: &[f32],
    w: &[f32],
    z: &mut [f32],
    m: usize,
    k: usize,
    n: usize,
    accumulate: bool,
) {
    sgemm(m, k, n, x, (k, 1), w, (1, k), accumulate, z);
}

/// `G = Dᵀ X` (`accumulate`: `G += Dᵀ X`) with `D` (`b × n`), `X` (`b × k`), `G` (`n × k`).
fn gemm_dtx(d: &[f32], x: &[f32], g: &mut [f32], b: usize, n: usize, k: usize, accumulate: bool) {
    sgemm(n, b, k, d, (1, n), x, (k, 1), accumulate, g);
}

/// `DX = D W` with `D` (`b × n`), `W` (`n × k`), `DX` (`b × k`).
fn gemm_dw(d: &[f32], w: &[f32], dx: &mut [f32], b: usize, n: usize, k: usize) {
    sgemm(b, n, k, d, (n, 1), w, (k, 1), false, dx);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// L = ½ Σ (y − t)², so ∂L/∂y = y − t.
    fn loss(net: &Mlp, x: &[f32], t: &[f32], batch: usize, task: usize) -> f64 {
        let mut ws = Workspace::default();
        let y = net.forward(x, batch, task, &mut ws);
        y.iter()
            .zip(t)
            .map(|(a, b)| 0.5 * ((a - b) as f64).powi(2))
            .sum()
    }

    fn check_gradients(n_tasks: usize, batch: usize) {
        let mut rng = crate::rng::stream(5, "gradcheck");
        let mut net = Mlp::new(&[3, 7, 5, 2], n_tasks, &mut rng);
        let task = n_tasks.saturating_sub(1);
        let x: Vec<f32> = (0..batch * 3)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let t: Vec<f32> = (0..batch * 2)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let mut ws = Workspace::default();
        let y = net.forward(&x, batch, task, &mut ws).to_vec();
        let d: Vec<f32> = y.iter().zip(&t).map(|(a, b)| a - b).collect();
        net.zero_grad();
        net.backward(&d, task, &mut ws);
        net.input_grad(&d, task, &mut ws);
        let dx = ws.input_grad().to_vec();
        let eps = 1e-2f32;
        let mut worst = 0.0f64;
        let mut compare = |analytic: f32, numeric: f64| {
            let err = (analytic as f64 - numeric).abs()
                / (numeric.abs().max(analytic.abs() as f64)).max(1e-2);
            worst = worst.max(err);
        };
        for i in 0..net.params.len() {
            let mut p = net.clone();
            p.params[i] += eps;
            let up = loss(&p, &x, &t, batch, task);
            p.params[i] -= 2.0 * eps;
            let down = loss(&p, &x, &t, batch, task);
            compare(net.grads[i], (up - down) / (2.0 * eps as f64));
        }
        for i in 0..net.task_params.len() {
            let mut p = net.clone();
            p.task_params[i] += eps;
            let up = loss(&p, &x, &t, batch, task);
            p.task_params[i] -= 2.0 * eps;
            let down = loss(&p, &x, &t, batch, task);
            compare(net.task_grads[i], (up - down) / (2.0 * eps as f64));
        }
        for i in 0..x.len() {
            let mut xp = x.clone();
            xp[i] += eps;
            let up = loss(&net, &xp, &t, batch, task);
            xp[i] -= 2.0 * eps;
            let down = loss(&net, &xp, &t, batch, task);
            compare(dx[i], (up - down) / (2.0 * eps as f64));
        }
        assert!(worst < 2e-2, "worst relative gradient error {worst}");
    }

    #[test]
    fn gradients_match_finite_differences() {
        for (tasks, batch) in [(0, 1), (0, 4), (2, 1), (2, 5)] {
            check_gradients(tasks, batch);
        }
    }

    #[test]
    fn batch_of_one_equals_gemm_path() {
        let mut rng = crate::rng::stream(1, "t");
        let net = Mlp::new(&[9, 17, 4], 0, &mut rng);
        let x: Vec<f32> = (0..27).map(|i| (i as f32 * 0.37).sin()).collect();
        let mut ws = Workspace::default();
        let batched = net.forward(&x, 3, 0, &mut ws).to_vec();
        for b in 0..3 {
            let one = net.forward(&x[b * 9..(b + 1) * 9], 1, 0, &mut ws).to_vec();
            for (a, c) in one.iter().zip(&batched[b * 4..(b + 1) * 4]) {
                assert!((a - c).abs() < 1e-5);
            }
        }
    }

    /// [`dot`]'s order written out one product at a time.
    fn dot_in_order(row: &[f32], x: &[f32]) -> f32 {
        let full = row.len() - row.len() % 16;
        let mut acc = [0.0f32; 16];
        for i in 0..full {
            acc[i % 16] += row[i] * x[i];
        }
        let mut s: f32 = acc.iter().sum();
        for i in full..row.len() {
            s += row[i] * x[i];
        }
        s
    }

    #[test]
    fn blocked_rows_sum_each_row_in_dot_order_bit_for_bit() {
        let mut rng = crate::rng::stream(5, "blocked");
        for cols in [16, 17, 31, 48, 100, 401] {
            for rows in 1..=9 {
                let w: Vec<f32> = (0..rows * cols)
                    .map(|_| rng.random::<f32>() - 0.5)
                    .collect();
                let x: Vec<Vec<f32>> = (0..2)
                    .map(|_| (0..cols).map(|_| rng.random::<f32>() * 4.0 - 2.0).collect())
                    .collect();
                let mut y = vec![f32::NAN; 2 * rows];
                matvec_rows(&w, &x.concat(), &mut y, rows, cols);
                for (r, row) in w.chunks_exact(cols).enumerate() {
                    let got = [y[r], y[rows + r], dot(row, &x[0])];
                    let want = [&x[0], &x[1], &x[0]].map(|x| dot_in_order(row, x));
                    assert_eq!(
                        got.map(f32::to_bits),
                        want.map(f32::to_bits),
                        "cols {cols}, rows {rows}, row {r}"
                    );
                }
            }
        }
    }

    #[test]
    fn narrow_rows_skip_the_reduction_bit_for_bit() {
        let mut rng = crate::rng::stream(3, "narrow");
        for cols in 1..16 {
            let rows = 5;
            let mut w: Vec<f32> = (0..rows * cols)
                .map(|_| rng.random::<f32>() - 0.5)
                .collect();
            let x: Vec<f32> = (0..cols)
                .map(|i| if i == 0 { 0.0 } else { 1.5 - i as f32 * 0.3 })
                .collect();
            // Rows whose products are all zeros of either sign: the sum's sign must agree.
            w[..cols].fill(-0.0);
            w[cols] = -1.0;
            let mut y = vec![f32::NAN; rows];
            matvec(&w, &x, &mut y, rows, cols);
            for (r, row) in w.chunks_exact(cols).enumerate() {
                assert_eq!(
                    y[r].to_bits(),
                    dot(row, &x).to_bits(),
                    "cols {cols}, row {r}"
                );
            }
        }
    }

    #[test]
    fn forward_rows_equals_batches_of_one_bit_for_bit() {
        for (tasks, sizes) in [(0, [21, 37, 3]), (2, [4, 40, 2])] {
            let mut rng = crate::rng::stream(4, "rows");
            let net = Mlp::new(&sizes, tasks, &mut rng);
            let n_in = sizes[0];
            for rows in 1..=3 {
                let x: Vec<f32> = (0..rows * n_in).map(|i| (i as f32 * 0.61).sin()).collect();
                let mut ws = Workspace::default();
                let together = net.forward_rows(&x, rows, tasks.saturating_sub(1), &mut ws);
                let together = together.to_vec();
                let mut one = Workspace::default();
                for (b, row) in x.chunks_exact(n_in).enumerate() {
                    let y = net.forward(row, 1, tasks.saturating_sub(1), &mut one);
                    assert_eq!(y, &together[b * sizes[2]..(b + 1) * sizes[2]]);
                }
            }
        }
    }

    #[test]
    fn backward_fresh_equals_zero_grad_then_backward() {
        for (tasks, batch) in [(0, 1), (0, 3), (2, 1), (2, 4)] {
            let mut rng = crate::rng::stream(6, "fresh");
            let mut net = Mlp::new(&[5, 16, 3], tasks, &mut rng);
            let task = tasks.saturating_sub(1);
            let x: Vec<f32> = (0..batch * 5).map(|i| (i as f32 * 0.9).cos()).collect();
            // Dead units (zero deltas) and stale gradients to be overwritten.
            net.params_mut()[..16]
                .iter_mut()
                .for_each(|w| *w = -w.abs());
            net.grads_mut().iter_mut().for_each(|g| *g = 7.0);
            net.task_grads.iter_mut().for_each(|g| *g = 7.0);
            let mut ws = Workspace::default();
            let d: Vec<f32> = net
                .forward(&x, batch, task, &mut ws)
                .iter()
                .map(|y| y - 0.25)
                .collect();
            let mut fresh = net.clone();
            net.zero_grad();
            net.backward(&d, task, &mut ws);
            fresh.backward_fresh(&d, task, &mut ws);
            let same = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(p, q)| p == q);
            assert!(
                same(net.grads(), fresh.grads()),
                "tasks {tasks}, batch {batch}"
            );
            assert!(
                same(net.task_grads(), fresh.task_grads()),
                "tasks {tasks}, batch {batch}"
            );
            assert!(net.grads().contains(&0.0) && net.grads().iter().any(|&g| g != 0.0));
        }
    }

    #[test]
    fn backward_adam_equals_backward_then_adam_then_soft_update_bit_for_bit() {
        use crate::nn::{Adam, AdamParams, soft_update};
        // Without and with tasks, tracked by a target or not, early steps (bias-corrected
        // second moment) and late ones (t past 17,000, the division skipped), with dead units;
        // the 130-wide layer's rows are fused (a tail past the last 16-lane chunk), the others
        // stepped as stored blocks.
        for (tasks, tracked, t0) in [
            (0, true, 0),
            (2, true, 0),
            (2, false, 20_000),
            (0, false, 3),
        ] {
            let mut rng = crate::rng::stream(7, "fused");
            let mut net = Mlp::new(&[5, FUSED_ROW_MIN + 2, 19, 3], tasks, &mut rng);
            let task = tasks.saturating_sub(1);
            net.params_mut()[..37]
                .iter_mut()
                .for_each(|w| *w = -w.abs());
            let mut target = net.params().iter().map(|w| w * 0.5).collect::<Vec<_>>();
            let mut adam = Adam::new(net.params().len(), AdamParams::default());
            adam.t = t0;
            let (mut net2, mut target2, mut adam2) = (net.clone(), target.clone(), adam.clone());
            let mut ws = Workspace::default();
            for step in 0..4 {
                let x: Vec<f32> = (0..5).map(|i| ((i + step) as f32 * 0.9).cos()).collect();
                let d: Vec<f32> = net
                    .forward(&x, 1, task, &mut ws)
                    .iter()
                    .map(|y| y - 0.25)
                    .collect();
                net.backward_fresh(&d, task, &mut ws);
                let (p, g) = net.params_and_grads();
                adam.step(p, g);
                if tracked {
                    soft_update(&mut target, net.params(), 0.01);
                }
                let d2: Vec<f32> = net2
                    .forward(&x, 1, task, &mut ws)
                    .iter()
                    .map(|y| y - 0.25)
                    .collect();
                assert_eq!(d, d2);
                let t = tracked.then_some((target2.as_mut_slice(), 0.01));
                net2.backward_adam(&d2, task, &mut ws, &mut adam2, t);
                let case = format!("tasks {tasks}, tracked {tracked}, t {}", adam.t);
                assert_eq!(net.params(), net2.params(), "{case}");
                assert_eq!(net.task_grads(), net2.task_grads(), "{case}");
                assert_eq!(adam, adam2, "{case}");
                assert_eq!(target, target2, "{case}");
            }
            assert!(net.grads().contains(&0.0), "no dead unit exercised");
        }
    }

    #[test]
    fn task_gains_switch_the_function() {
        let mut rng = crate::rng::stream(2, "t");
        let mut net = Mlp::new(&[2, 4, 1], 2, &mut rng);
        let n = net.task_params().len() / 2;
        net.task_params_mut()[n..]
            .iter_mut()
            .for_each(|v| *v *= 3.0);
        let mut ws = Workspace::default();
        let a = net.forward(&[0.3, -0.2], 1, 0, &mut ws)[0];
        let b = net.forward(&[0.3, -0.2], 1, 1, &mut ws)[0];
        assert_ne!(a, b);
        // Shared parameters exclude the task-specific gains and biases.
        assert_eq!(net.params().len(), 2 * 4 + 4);
    }

    #[test]
    fn normal_initialisation_has_fan_in_variance_and_zero_biases() {
        let mut rng = crate::rng::stream(3, "t");
        let mut net = Mlp::new(&[400, 200, 3], 2, &mut rng);
        net.init_normal(&mut rng);
        let w = &net.params()[..400 * 200];
        let mean_sq: f32 = w.iter().map(|v| v * v).sum::<f32>() / w.len() as f32;
        assert!((mean_sq - 1.0 / 400.0).abs() < 1e-4, "{mean_sq}");
        let w = &net.params()[400 * 200..];
        let mean_sq: f32 = w.iter().map(|v| v * v).sum::<f32>() / w.len() as f32;
        assert!((mean_sq - 1.0 / 200.0).abs() < 5e-4, "{mean_sq}");
        // Per task and layer: gains 1 then biases 0.
        let mut expect = Vec::new();
        for n in [200, 3] {
            expect.extend(std::iter::repeat_n(1.0, n));
            expect.extend(std::iter::repeat_n(0.0, n));
        }
        assert_eq!(net.task_params(), [expect.clone(), expect].concat());
    }

    #[test]
    fn initialisation_matches_pytorch_bounds() {
        let mut rng = crate::rng::stream(3, "t");
        let net = Mlp::new(&[400, 200], 0, &mut rng);
        let bound = 1.0 / 20.0;
        assert!(net.params().iter().all(|v| v.abs() <= bound));
        let mean_sq: f32 =
            net.params().iter().map(|v| v * v).sum::<f32>() / net.params().len() as f32;
        assert!((mean_sq - bound * bound / 3.0).abs() < 1e-4);
    }
}
