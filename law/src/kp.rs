//! The Krasnoselskii-Pokrovskii (KP) hysteresis model of the paper (Webb et al. 2000, Eq. 6).
//!
//! # Grid and operators
//! The input interval `[s_min, s_max]` carries `K` grid points `s_k = s_min + k*dT`,
//! `dT = (s_max - s_min)/(K - 1)`. Operator `(i, j)`, `j >= i`, has the falling threshold
//! `s1 = s_i` and the rising threshold `s2 = s_j`; there are `N = K(K+1)/2` of them, stored
//! in the paper's Eq. 6 order `theta_11, theta_12 .. theta_1K, theta_22 .. theta_KK`.
//!
//! Each operator keeps a memory `p` in `[0, 1]` (its position along the ridge). For a sampled
//! input `T` the update is the clamp `p <- clamp(p, ramp(T - s2), ramp(T - s1))` with
//! `ramp(x) = clamp(x/a, 0, 1)` and rise interval `a = dT`; that is the paper's
//! `max(xi, r(T - s2))` on rising input and `min(xi, r(T - s1))` on falling input, with the
//! ridge `r(x) = 2*ramp(x) - 1`.
//!
//! # Operator range (the offset the paper leaves out)
//! The paper's H has no offset, yet y = 0 in full martensite. This model maps each operator to
//! either [`OperatorRange::Unit`] (`phi = p`, in [0, 1]: all operators are 0 in full martensite,
//! so y = 0 there with `bias = 0`; the default) or [`OperatorRange::Signed`] (`phi = 2p - 1`,
//! the paper's literal ridge; then a `bias` equal to the sum of the weights is needed for y = 0).
//! The output is `H = bias + sum_k theta_k * phi_k`. The bias is a fixed model parameter, not
//! adapted.
//!
//! # Exact inverse
//! With all weights `>= 0`, `T -> H_mem(T)` (the output the model would give if the next input
//! were `T`, from the current memory) is continuous, non-decreasing and piecewise linear.
//! Because `a = dT`, each operator's rising part lies inside the grid cell `[s2, s2 + a]` and
//! its falling part inside `[s1, s1 + a]`, so the inverse is found cell by cell: one pass over
//! the operators gives each cell's rise, and the cell that brackets the target is solved
//! exactly between its (at most `2K`) breakpoints. No iteration, no tolerance.

use serde::{Deserialize, Serialize};

/// Upper bound on the grid size `K` supported without allocation in the inverse.
pub const K_MAX: usize = 64;

/// How an operator's ridge position maps to its output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum OperatorRange {
    /// Operators on [0, 1] (0 in full martensite). Default.
    #[default]
    Unit,
    /// Operators on [-1, 1], the paper's literal ridge.
    Signed,
}

impl OperatorRange {
    /// Output of an operator at ridge position `p`.
    #[inline]
    pub(crate) fn phi(self, p: f64) -> f64 {
        match self {
            OperatorRange::Unit => p,
            OperatorRange::Signed => 2.0 * p - 1.0,
        }
    }
    /// Output change per unit change of `p`.
    #[inline]
    pub fn span(self) -> f64 {
        match self {
            OperatorRange::Unit => 1.0,
            OperatorRange::Signed => 2.0,
        }
    }
}

/// `x.clamp(lo, hi)` for `lo <= hi`, which callers guarantee (no assertion on the tick path).
#[inline(always)]
fn clamp_ordered(x: f64, lo: f64, hi: f64) -> f64 {
    if x < lo {
        lo
    } else if x > hi {
        hi
    } else {
        x
    }
}

/// What [`KpModel::inverse`] needs of the memory before it looks at its target.
struct Cells {
    rise: [f64; K_MAX],
    y_lo: f64,
}

/// Errors building a KP model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum KpBuildError {
    /// `K` must be between 2 and [`K_MAX`].
    GridSize(usize),
    /// `s_min < s_max` and both finite are required.
    InputRange,
    /// The weight vector length must be `K(K+1)/2`.
    WeightCount {
        /// k(k+1)/2.
        expected: usize,
        /// Given.
        got: usize,
    },
    /// Weights must be finite and `>= 0` (the inverse relies on monotonicity).
    NegativeOrNonFiniteWeight(usize),
    /// The bias must be finite.
    Bias,
}

impl core::fmt::Display for KpBuildError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            KpBuildError::GridSize(k) => write!(f, "grid size k = {k} must be between 2 and {K_MAX}"),
            KpBuildError::InputRange => write!(f, "s_min must be finite and below s_max"),
            KpBuildError::WeightCount { expected, got } => {
                write!(f, "expected {expected} weights (k(k+1)/2), got {got}")
            }
            KpBuildError::NegativeOrNonFiniteWeight(i) => {
                write!(f, "weight {i} is negative or not finite")
            }
            KpBuildError::Bias => write!(f, "bias must be finite"),
        }
    }
}

impl std::error::Error for KpBuildError {}

/// Number of operators for grid size `k`.
pub const fn n_operators(k: usize) -> usize {
    k * (k + 1) / 2
}

/// A KP model: grid, weights and operator memory. All storage is allocated at construction;
/// [`KpModel::update`], [`KpModel::output_at`] and [`KpModel::inverse`] allocate nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct KpModel {
    s_min: f64,
    s_max: f64,
    k: usize,
    a: f64,
    range: OperatorRange,
    bias: f64,
    /// Weights in Eq. 6 order.
    weights: Vec<f64>,
    /// Ridge position of each operator, in [0, 1].
    pub(crate) p: Vec<f64>,
    /// Row (falling-threshold index i) of each operator.
    row: Vec<u8>,
    /// Column (rising-threshold index j) of each operator.
    col: Vec<u8>,
    /// The grid `s_min + a * j`, j < K: operator n's falling threshold s1 is
    /// `grid[row[n]]`, its rising threshold s2 `grid[col[n]]` (K values instead of two
    /// arrays of N: a 64-channel controller's per-tick working set shrinks by 93 KB).
    pub(crate) grid: [f64; K_MAX],
    pub(crate) inv_a: f64,
    /// Last input applied through [`KpModel::update`].
    pub(crate) last_input: f64,
}

impl KpModel {
    /// A model with uniform weights `w0`, memory "far below s_min" (every operator at 0).
    pub fn uniform(s_min: f64, s_max: f64, k: usize, range: OperatorRange, w0: f64) -> Result<Self, KpBuildError> {
        let n = n_operators(k.max(2));
        Self::with_weights(s_min, s_max, k, range, 0.0, vec![w0; n])
    }

    /// A model with the given weights (Eq. 6 order) and bias.
    pub fn with_weights(
        s_min: f64,
        s_max: f64,
        k: usize,
        range: OperatorRange,
        bias: f64,
        weights: Vec<f64>,
    ) -> Result<Self, KpBuildError> {
        if !(2..=K_MAX).contains(&k) {
            return Err(KpBuildError::GridSize(k));
        }
        if !(s_min.is_finite() && s_max.is_finite() && s_min < s_max) {
            return Err(KpBuildError::InputRange);
        }
        let n = n_operators(k);
        if weights.len() != n {
            return Err(KpBuildError::WeightCount { expected: n, got: weights.len() });
        }
        if let Some(i) = weights.iter().position(|w| !(w.is_finite() && *w >= 0.0)) {
            return Err(KpBuildError::NegativeOrNonFiniteWeight(i));
        }
        if !bias.is_finite() {
            return Err(KpBuildError::Bias);
        }
        let mut row = Vec::with_capacity(n);
        let mut col = Vec::with_capacity(n);
        for i in 0..k {
            for j in i..k {
                row.push(i as u8);
                col.push(j as u8);
            }
        }
        let a = (s_max - s_min) / (k as f64 - 1.0);
        let mut grid = [0.0; K_MAX];
        for (j, g) in grid.iter_mut().enumerate().take(k) {
            *g = s_min + a * j as f64;
        }
        Ok(KpModel {
            s_min,
            s_max,
            k,
            a,
            grid,
            inv_a: 1.0 / a,
            range,
            bias,
            weights,
            p: vec![0.0; n],
            row,
            col,
            last_input: f64::NEG_INFINITY,
        })
    }

    /// Grid size K.
    pub fn k(&self) -> usize {
        self.k
    }
    /// Number of operators N.
    pub fn n(&self) -> usize {
        self.weights.len()
    }
    /// Lower end of the input interval.
    pub fn s_min(&self) -> f64 {
        self.s_min
    }
    /// Upper end of the input interval.
    pub fn s_max(&self) -> f64 {
        self.s_max
    }
    /// Operator range.
    pub fn range(&self) -> OperatorRange {
        self.range
    }
    /// Fixed output offset.
    pub fn bias(&self) -> f64 {
        self.bias
    }
    /// Weights in Eq. 6 order.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }
    /// Mutable weights (the adaptation law writes them; callers must keep them `>= 0`).
    pub fn weights_mut(&mut self) -> &mut [f64] {
        &mut self.weights
    }
    /// Last input given to [`KpModel::update`] (`-inf` before the first).
    pub fn last_input(&self) -> f64 {
        self.last_input
    }
    /// Grid point `s_k`.
    pub fn grid(&self, k: usize) -> f64 {
        self.s_min + self.a * k as f64
    }
    /// Index in Eq. 6 order of operator `(i, j)`, `i <= j < K`.
    pub fn index(&self, i: usize, j: usize) -> usize {
        debug_assert!(i <= j && j < self.k);
        self.geom().index(i, j)
    }

    /// Reset the memory to "far below s_min" (every operator at its lowest output).
    pub fn reset_memory(&mut self) {
        self.p.iter_mut().for_each(|p| *p = 0.0);
        self.last_input = f64::NEG_INFINITY;
    }

    #[inline]
    fn ramp(&self, x: f64) -> f64 {
        (x * self.inv_a).clamp(0.0, 1.0)
    }

    /// `ramp(t - grid[j])` for every grid point j < K.
    #[inline]
    fn ramps(&self, t: f64) -> [f64; K_MAX] {
        let mut r = [0.0; K_MAX];
        for (r, g) in r.iter_mut().zip(&self.grid).take(self.k) {
            *r = self.ramp(t - g);
        }
        r
    }

    /// Apply input `t` (clamped to `[s_min, s_max]`), update the memory, return the output.
    pub fn update(&mut self, t: f64) -> f64 {
        self.update_with_norm(t).0
    }

    /// [`KpModel::update`], returning also `F^T F` of the new memory (what
    /// [`KpModel::regressor_norm`] gives after it), both in the one pass over the memory.
    pub fn update_with_norm(&mut self, t: f64) -> (f64, f64) {
        let t = t.clamp(self.s_min, self.s_max);
        let range = self.range;
        let span = range.span();
        let mut y = self.bias;
        let lo_phi = range.phi(0.0);
        let mut sum_w = 0.0;
        let mut ff = 0.0;
        // ramp(T - s) at each grid point: operator (i, j)'s ridge is clamped between the ramp
        // at its rising threshold (column j) and the one at its falling threshold (row i).
        // Row by row is Eq. 6 order, so every sum runs in the order of the operators.
        let ramps = self.ramps(t);
        let k = self.k;
        let mut n0 = 0;
        for i in 0..k {
            let len = k - i;
            let hi = ramps[i];
            let lo = &ramps[i..k];
            let p = &mut self.p[n0..n0 + len];
            let w = &self.weights[n0..n0 + len];
            for ((p, &w), &lo) in p.iter_mut().zip(w).zip(lo) {
                let q = clamp_ordered(*p, lo, hi);
                *p = q;
                y += w * q * span;
                sum_w += w;
                let phi = range.phi(q);
                ff += phi * phi;
            }
            n0 += len;
        }
        self.last_input = t;
        (y + lo_phi * sum_w, ff)
    }

    /// Operator outputs `phi_k` of the current memory (the regressor F of the adaptation law),
    /// written into `out` (length N). Returns `F^T F`.
    pub fn regressor(&self, out: &mut [f64]) -> f64 {
        let mut ff = 0.0;
        for (o, p) in out.iter_mut().zip(&self.p) {
            let phi = self.range.phi(*p);
            *o = phi;
            ff += phi * phi;
        }
        ff
    }

    /// `F^T F` of the current memory, what [`KpModel::regressor`] returns, without writing F.
    pub fn regressor_norm(&self) -> f64 {
        let mut ff = 0.0;
        for p in &self.p {
            let phi = self.range.phi(*p);
            ff += phi * phi;
        }
        ff
    }

    /// One gradient step along the current memory's regressor, with projection:
    /// `w <- clamp(w + g * phi_n, 0, w_max)` for every operator n. The same as stepping
    /// along [`KpModel::regressor`]'s F, without a copy of F per channel.
    pub fn step_weights(&mut self, g: f64, w_max: f64) {
        let range = self.range;
        for (w, p) in self.weights.iter_mut().zip(&self.p) {
            *w = (*w + g * range.phi(*p)).clamp(0.0, w_max);
        }
    }

    /// Output of the current memory without changing it (the last update's output).
    pub fn output(&self) -> f64 {
        let mut y = self.bias;
        for (w, p) in self.weights.iter().zip(&self.p) {
            y += w * self.range.phi(*p);
        }
        y
    }

    /// The output the model would give for input `t` from the current memory, without changing it.
    pub fn output_at(&self, t: f64) -> f64 {
        let t = t.clamp(self.s_min, self.s_max);
        let mut y = self.bias;
        let ramps = self.ramps(t);
        for n in 0..self.p.len() {
            let p = self.p[n].clamp(ramps[self.col[n] as usize], ramps[self.row[n] as usize]);
            y += self.weights[n] * self.range.phi(p);
        }
        y
    }

    /// Smallest and largest output reachable from the current memory within `[s_min, s_max]`.
    pub fn reachable(&self) -> (f64, f64) {
        (self.output_at(self.s_min), self.output_at(self.s_max))
    }

    /// Exact inverse along the current memory: the input `T` in `[s_min, s_max]` with
    /// `output_at(T) == r`, saturated at the ends when `r` lies outside the reachable range.
    /// Where the model is flat at level `r`, the returned `T` is the lowest such input.
    pub fn inverse(&self, r: f64) -> f64 {
        self.inverse_on(&self.cells(), r)
    }

    /// [`KpModel::inverse`] of two targets on the same memory (the cells are summed once).
    pub fn inverse2(&self, r1: f64, r2: f64) -> (f64, f64) {
        let c = self.cells();
        inverse2_in(&self.geom(), |i| c.rise[i], c.y_lo, r1, r2, |n| (self.weights[n], self.p[n]))
    }

    /// The current memory's output at s_min and its rise across each grid cell.
    fn cells(&self) -> Cells {
        let span = self.range.span();
        let phi0 = self.range.phi(0.0);
        // Rise of H_mem across each cell c = [s_c, s_c + a]; cells 0..K-1 lie inside the range
        // (cell K-1 starts at s_max and is outside). Operator (i, j) adds its falling part
        // (0 to p) to cell i and its rising part (p to 1) to cell j. Row by row, cell c
        // receives its parts in Eq. 6 order of the operators, as one pass by operator would
        // add them: the rising parts of rows i < c, then row c's own.
        let mut rise = [0.0f64; K_MAX];
        let mut y_lo = self.bias;
        let k = self.k;
        let mut n0 = 0;
        for i in 0..k {
            let len = k - i;
            let w = &self.weights[n0..n0 + len];
            let p = &self.p[n0..n0 + len];
            let (own, right) = rise[i..k].split_first_mut().expect("i < k");
            // the diagonal operator (i, i): both parts in cell i
            let mut acc = *own;
            y_lo += w[0] * phi0;
            acc += w[0] * span * p[0];
            acc += w[0] * span * (1.0 - p[0]);
            for ((r, &w), &p) in right.iter_mut().zip(&w[1..]).zip(&p[1..]) {
                y_lo += w * phi0;
                acc += w * span * p;
                *r += w * span * (1.0 - p);
            }
            *own = acc;
            n0 += len;
        }
        Cells { rise, y_lo }
    }

    fn inverse_on(&self, cells: &Cells, r: f64) -> f64 {
        inverse_in(&self.geom(), |c| cells.rise[c], cells.y_lo, r, |n| (self.weights[n], self.p[n]))
    }

    /// What [`inverse_in`] needs of the grid.
    pub(crate) fn geom(&self) -> Geom {
        Geom { k: self.k, a: self.a, s_min: self.s_min, s_max: self.s_max, span: self.range.span() }
    }

    /// Reference inverse by bisection on [`KpModel::output_at`] (the baseline the benchmark
    /// compares against; `iters` halvings of the input interval).
    pub fn inverse_bisection(&self, r: f64, iters: u32) -> f64 {
        let (mut lo, mut hi) = (self.s_min, self.s_max);
        if r <= self.output_at(lo) {
            return lo;
        }
        if r >= self.output_at(hi) {
            return hi;
        }
        for _ in 0..iters {
            let mid = 0.5 * (lo + hi);
            if self.output_at(mid) < r {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    }

    /// The memory (ridge positions), for saving and inspection.
    pub fn memory(&self) -> &[f64] {
        &self.p
    }
}

/// The grid of a KP model as the inverse sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Geom {
    pub k: usize,
    pub a: f64,
    pub s_min: f64,
    pub s_max: f64,
    pub span: f64,
}

impl Geom {
    /// Index in Eq. 6 order of operator `(i, j)`, `i <= j < K` ([`KpModel::index`]).
    #[inline(always)]
    pub(crate) fn index(&self, i: usize, j: usize) -> usize {
        i * self.k - i * i.saturating_sub(1) / 2 + (j - i)
    }
}

/// Breakpoints of the model's output inside one grid cell, (position, slope change), the
/// first `n` of `at` in use; room for `N`, at least the grid's K + 1.
struct Breakpoints<const N: usize> {
    at: [(f64, f64); N],
    n: usize,
}

impl<const N: usize> Breakpoints<N> {
    #[inline(always)]
    fn new() -> Self {
        Breakpoints { at: [(0.0, 0.0); N], n: 0 }
    }
}

/// The grids up to this K take their breakpoints' room sized for it, not for [`K_MAX`]:
/// clearing room for 65 (1 KB) on every inverse was a twelfth of a batched tick of the
/// paper's law at K = 13 (a `memset` call), where 17 are cleared in a few stores.
const SMALL_K: usize = 16;

/// The grid cell in which the memory's output reaches `r`, with the output at the cell's
/// start; or, where `r` is outside the reachable range, the saturated input.
#[inline(always)]
fn find_cell(g: &Geom, rise: &impl Fn(usize) -> f64, y_lo: f64, r: f64) -> Result<(usize, f64), f64> {
    if !(r > y_lo) {
        return Err(g.s_min);
    }
    let mut acc = y_lo;
    for c in 0..g.k - 1 {
        let dr = rise(c);
        if acc + dr >= r {
            return Ok((c, acc));
        }
        acc += dr;
    }
    Err(g.s_max)
}

/// The breakpoints of the output inside `cell`, sorted by position, and the slope at its
/// start. Inside the cell the output rises by
/// `sum_col w*span*max(0, tau - a*p)/a + sum_row w*span*min(tau, a*p)/a`: breakpoints at
/// `a*p` with slope change +w*span/a (a column operator starts rising) or -w*span/a (a row
/// operator stops its falling-branch contribution). At most K + 1 of them (the K - cell
/// operators of the row, the cell + 1 of the column). Each is written whether it counts or
/// not and counted by its condition: a branch per operator on its memory would be
/// mispredicted about every other time.
#[inline(always)]
fn breakpoints<const N: usize>(g: &Geom, cell: usize, wp: &impl Fn(usize) -> (f64, f64), bp: &mut Breakpoints<N>) -> f64 {
    let k = g.k;
    let span = g.span;
    let mut nb = 0;
    let mut slope = 0.0;
    let inv_a = 1.0 / g.a;
    // row `cell`: operators (cell, j), j >= cell, contiguous in Eq. 6 order
    let row_start = g.index(cell, cell);
    for n in row_start..row_start + (k - cell) {
        let (w, p) = wp(n);
        let ap = g.a * p;
        let on = w != 0.0 && ap > 0.0;
        // contributes slope w*span/a on [0, ap)
        slope += if on { w * span * inv_a } else { 0.0 };
        bp.at[nb] = (ap, -w * span * inv_a);
        nb += on as usize;
    }
    // column `cell`: operators (i, cell), i <= cell
    for i in 0..=cell {
        let (w, p) = wp(g.index(i, cell));
        let ap = g.a * p;
        // contributes slope w*span/a on [ap, a)
        bp.at[nb] = (ap, w * span * inv_a);
        nb += (w != 0.0 && ap < g.a) as usize;
    }
    // insertion sort by position (stable: breakpoints at one position keep their order)
    let at = &mut bp.at[..nb];
    for x in 1..nb {
        let mut y = x;
        while y > 0 && at[y - 1].0 > at[y].0 {
            at.swap(y - 1, y);
            y -= 1;
        }
    }
    bp.n = nb;
    slope
}

/// The input in `cell` where the output has risen by `need` from the cell's start.
#[inline(always)]
fn walk<const N: usize>(g: &Geom, cell: usize, bp: &Breakpoints<N>, slope0: f64, need: f64) -> f64 {
    let nb = bp.n;
    let bp = &bp.at[..nb];
    let mut slope = slope0;
    let mut tau = 0.0;
    let mut got = 0.0;
    let mut idx = 0;
    loop {
        let next = if idx < nb { bp[idx].0 } else { g.a };
        let seg = (next - tau) * slope;
        if slope > 0.0 && got + seg >= need {
            tau += (need - got) / slope;
            break;
        }
        got += seg;
        tau = next;
        if idx >= nb {
            break;
        }
        // apply every breakpoint at this position
        while idx < nb && bp[idx].0 <= tau {
            slope += bp[idx].1;
            idx += 1;
        }
        if slope < 0.0 {
            slope = 0.0; // round-off guard
        }
    }
    (g.s_min + g.a * cell as f64 + tau.min(g.a)).clamp(g.s_min, g.s_max)
}

/// The inverse of `r` once its cell is found (or its saturated input, from [`find_cell`]),
/// with `bp` as the breakpoints' room.
#[inline(always)]
fn inverse_from<const N: usize>(
    g: &Geom,
    found: Result<(usize, f64), f64>,
    r: f64,
    wp: &impl Fn(usize) -> (f64, f64),
    bp: &mut Breakpoints<N>,
) -> f64 {
    match found {
        Err(t) => t,
        Ok((cell, acc)) => {
            let slope = breakpoints(g, cell, wp, bp);
            walk(g, cell, bp, slope, r - acc)
        }
    }
}

/// The exact inverse of [`KpModel::inverse`] for a memory whose rise across cell c is
/// `rise(c)` and whose output at `s_min` is `y_lo`, reading operator n's weight and ridge
/// position through `wp(n)`: one channel's model and one lane of a batch ([`crate::batch`])
/// share it, so both find the same target from the same memory.
#[inline(always)]
pub(crate) fn inverse_in(g: &Geom, rise: impl Fn(usize) -> f64, y_lo: f64, r: f64, wp: impl Fn(usize) -> (f64, f64)) -> f64 {
    let found = find_cell(g, &rise, y_lo, r);
    // filled in place: returned by value, the breakpoints would be copied every call
    if g.k <= SMALL_K {
        inverse_from(g, found, r, &wp, &mut Breakpoints::<{ SMALL_K + 1 }>::new())
    } else {
        inverse_from(g, found, r, &wp, &mut Breakpoints::<{ K_MAX + 1 }>::new())
    }
}

/// [`inverse_in`] of two targets on one memory; where both lie in one cell (the
/// feed-forward's two targets, a few ms of reference apart, nearly always do) its
/// breakpoints are gathered and sorted once. The same two results as two calls.
#[inline(always)]
pub(crate) fn inverse2_in(
    g: &Geom,
    rise: impl Fn(usize) -> f64,
    y_lo: f64,
    r1: f64,
    r2: f64,
    wp: impl Fn(usize) -> (f64, f64),
) -> (f64, f64) {
    let (c1, c2) = (find_cell(g, &rise, y_lo, r1), find_cell(g, &rise, y_lo, r2));
    if g.k <= SMALL_K {
        inverse2_from(g, c1, c2, r1, r2, &wp, &mut Breakpoints::<{ SMALL_K + 1 }>::new())
    } else {
        inverse2_from(g, c1, c2, r1, r2, &wp, &mut Breakpoints::<{ K_MAX + 1 }>::new())
    }
}

/// [`inverse2_in`] once both cells are found, with `bp` as the breakpoints' room.
#[inline(always)]
fn inverse2_from<const N: usize>(
    g: &Geom,
    c1: Result<(usize, f64), f64>,
    c2: Result<(usize, f64), f64>,
    r1: f64,
    r2: f64,
    wp: &impl Fn(usize) -> (f64, f64),
    bp: &mut Breakpoints<N>,
) -> (f64, f64) {
    match (c1, c2) {
        (Ok((a, acc1)), Ok((b, acc2))) if a == b => {
            let slope = breakpoints(g, a, wp, bp);
            (walk(g, a, bp, slope, r1 - acc1), walk(g, a, bp, slope, r2 - acc2))
        }
        _ => (inverse_from(g, c1, r1, wp, bp), inverse_from(g, c2, r2, wp, bp)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(k: usize) -> KpModel {
        KpModel::uniform(-10.0, 60.0, k, OperatorRange::Unit, 1.0).unwrap()
    }

    /// The definitions by operator, in Eq. 6 order, that the row-by-row passes replace.
    fn update_by_operator(m: &mut KpModel, t: f64) -> (f64, f64) {
        let t = t.clamp(m.s_min, m.s_max);
        let span = m.range.span();
        let (mut y, mut sum_w) = (m.bias, 0.0);
        let ramps = m.ramps(t);
        for n in 0..m.p.len() {
            let q = m.p[n].clamp(ramps[m.col[n] as usize], ramps[m.row[n] as usize]);
            m.p[n] = q;
            y += m.weights[n] * q * span;
            sum_w += m.weights[n];
        }
        m.last_input = t;
        let mut ff = 0.0;
        for p in &m.p {
            let phi = m.range.phi(*p);
            ff += phi * phi;
        }
        (y + m.range.phi(0.0) * sum_w, ff)
    }

    fn cells_by_operator(m: &KpModel) -> Cells {
        let span = m.range.span();
        let mut rise = [0.0f64; K_MAX];
        let mut y_lo = m.bias;
        for n in 0..m.p.len() {
            let (w, p) = (m.weights[n], m.p[n]);
            y_lo += w * m.range.phi(0.0);
            rise[m.row[n] as usize] += w * span * p;
            rise[m.col[n] as usize] += w * span * (1.0 - p);
        }
        Cells { rise, y_lo }
    }

    #[test]
    fn row_by_row_passes_equal_the_definition_by_operator_bit_for_bit() {
        // xorshift: uneven weights (some zero) and an input wandering with reversals
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        for (k, range) in [(13, OperatorRange::Unit), (13, OperatorRange::Signed), (2, OperatorRange::Unit), (40, OperatorRange::Signed)] {
            let n = n_operators(k);
            let weights: Vec<f64> = (0..n).map(|_| if next() < 0.2 { 0.0 } else { next() * 3e-4 }).collect();
            let mut fast = KpModel::with_weights(20.0, 90.0, k, range, 1e-3, weights).unwrap();
            let mut slow = fast.clone();
            let mut t = 40.0;
            for step in 0..4000 {
                t += (next() - 0.5) * if step % 300 < 150 { 3.0 } else { 0.4 } + if step % 1000 < 500 { 0.05 } else { -0.05 };
                let t_in = if step % 97 == 0 { t + 80.0 } else { t }; // some inputs beyond s_max
                let a = fast.update_with_norm(t_in);
                let b = update_by_operator(&mut slow, t_in);
                assert_eq!((a.0.to_bits(), a.1.to_bits()), (b.0.to_bits(), b.1.to_bits()), "k {k}, step {step}");
                assert_eq!(fast.p, slow.p);
                let (c, d) = (fast.cells(), cells_by_operator(&slow));
                assert_eq!(c.y_lo.to_bits(), d.y_lo.to_bits(), "k {k}, step {step}");
                assert_eq!(c.rise.map(f64::to_bits), d.rise.map(f64::to_bits), "k {k}, step {step}");
            }
        }
    }

    #[test]
    fn index_follows_eq6_order() {
        let m = model(13);
        let mut n = 0;
        for i in 0..13 {
            for j in i..13 {
                assert_eq!(m.row[n] as usize, i);
                assert_eq!(m.col[n] as usize, j);
                n += 1;
            }
        }
        assert_eq!(n, 91);
        assert_eq!(m.n(), 91);
    }

    /// Single operator, hand-worked: K = 2 on [0, 10] has a = 10 and operators
    /// (0,0) s1=s2=0, (0,1) s1=0 s2=10, (1,1) s1=s2=10.
    #[test]
    fn single_operator_rise_and_reversal_by_hand() {
        // weight only on operator (0,0): rises on [0, 10], falls on [0, 10]
        let mut m = KpModel::with_weights(0.0, 10.0, 2, OperatorRange::Unit, 0.0, vec![1.0, 0.0, 0.0]).unwrap();
        assert_eq!(m.update(0.0), 0.0);
        assert!((m.update(2.5) - 0.25).abs() < 1e-15);
        assert!((m.update(7.5) - 0.75).abs() < 1e-15);
        // reversal: operator (0,0) has s1 = 0 so the falling ridge min(p, ramp(T - 0)) gives
        // the same line: a zero-width operator, no hysteresis
        assert!((m.update(5.0) - 0.5).abs() < 1e-15);
    }

    #[test]
    fn off_diagonal_operator_has_a_flat_segment_after_reversal() {
        // K = 3 on [0, 20], a = 10. Operator (0,1): s1 = 0, s2 = 10.
        let mut w = vec![0.0; 6];
        w[1] = 1.0; // (0,1)
        let mut m = KpModel::with_weights(0.0, 20.0, 3, OperatorRange::Unit, 0.0, w).unwrap();
        assert_eq!(m.update(5.0), 0.0); // below s2: not yet rising
        assert!((m.update(15.0) - 0.5).abs() < 1e-15); // half way up the rising ridge
        assert!((m.update(20.0) - 1.0).abs() < 1e-15); // saturated
                                                       // falling: stays at 1 until T < s1 + a = 10, then follows ramp(T - 0)
        assert!((m.update(12.0) - 1.0).abs() < 1e-15);
        assert!((m.update(10.0) - 1.0).abs() < 1e-15);
        assert!((m.update(4.0) - 0.4).abs() < 1e-15);
        // rising again: flat at 0.4 until the rising ridge catches up at T = 10 + 4
        assert!((m.update(12.0) - 0.4).abs() < 1e-15);
        assert!((m.update(14.0) - 0.4).abs() < 1e-15);
        assert!((m.update(16.0) - 0.6).abs() < 1e-15);
    }

    #[test]
    fn signed_range_matches_the_papers_ridge() {
        let mut w = vec![0.0; 6];
        w[1] = 1.0;
        let mut m = KpModel::with_weights(0.0, 20.0, 3, OperatorRange::Signed, 0.0, w).unwrap();
        assert_eq!(m.update(0.0), -1.0); // r(x) = -1 for x < 0
        assert!((m.update(15.0) - 0.0).abs() < 1e-15); // -1 + 2*5/10
        assert_eq!(m.update(20.0), 1.0);
    }

    #[test]
    fn nested_minor_loops_have_return_point_memory() {
        let mut m = model(13);
        m.update(-10.0);
        m.update(45.0);
        let y_a = m.update(20.0); // reversal point A (falling)
        m.update(35.0); // minor loop up
        let y_b = m.update(28.0); // nested reversal B
        m.update(32.0); // nested minor loop up
                        // back down to B's input: the nested loop closes at B
        let y_b2 = m.update(28.0);
        assert!((y_b2 - y_b).abs() < 1e-12, "{y_b} vs {y_b2}");
        // and down to A's input: the outer minor loop closes at A
        let y_a2 = m.update(20.0);
        assert!((y_a2 - y_a).abs() < 1e-12, "{y_a} vs {y_a2}");
        // wiping out: going above the outer loop's top (35) erases B's memory; coming
        // back down must follow the branch from the new maximum, not B's.
        let up = m.update(50.0);
        let y_50_down_a = m.update(28.0);
        let mut fresh = model(13);
        fresh.update(-10.0);
        fresh.update(50.0);
        let y_50_down_b = fresh.update(28.0);
        assert!(up > y_a);
        assert!((y_50_down_a - y_50_down_b).abs() < 1e-12);
    }

    #[test]
    fn ascending_and_descending_branches_differ_hysteresis() {
        let mut m = model(13);
        m.update(-10.0);
        let up = m.update(25.0);
        m.update(60.0);
        let down = m.update(25.0);
        assert!(down > up + 1.0, "down {down} up {up}");
    }

    #[test]
    fn inverse_is_exact_inside_the_reachable_range() {
        let mut m = model(13);
        // varied weights
        for (i, w) in m.weights_mut().iter_mut().enumerate() {
            *w = 0.1 + ((i * 37) % 11) as f64 * 0.05;
        }
        // one weight zero to exercise flat pieces
        m.weights_mut()[5] = 0.0;
        let path = [-10.0, 30.0, 12.0, 44.0, 37.5, 52.0, 0.0, 18.3, 60.0, 25.0];
        for &t in &path {
            m.update(t);
            let (lo, hi) = m.reachable();
            for s in 0..=200 {
                let r = lo + (hi - lo) * s as f64 / 200.0;
                let tr = m.inverse(r);
                let back = m.output_at(tr);
                assert!((back - r).abs() < 1e-9, "r {r} back {back} tr {tr} at memory input {t}");
            }
            // saturation outside the range
            assert_eq!(m.inverse(lo - 1.0), m.s_min());
            assert_eq!(m.inverse(hi + 1.0), m.s_max());
        }
    }

    #[test]
    fn inverse_is_continuous_with_the_current_input() {
        // the inverse of the current output is (up to flat pieces) the current input
        let mut m = model(13);
        m.update(-10.0);
        let y = m.update(33.3);
        let t = m.inverse(y);
        assert!((m.output_at(t) - y).abs() < 1e-9);
        assert!(t <= 33.3 + 1e-9);
    }

    #[test]
    fn inverse_agrees_with_bisection() {
        let mut m = model(13);
        m.update(-10.0);
        m.update(40.0);
        m.update(15.0);
        let (lo, hi) = m.reachable();
        let r = 0.3 * lo + 0.7 * hi;
        let a = m.inverse(r);
        let b = m.inverse_bisection(r, 60);
        assert!((m.output_at(a) - m.output_at(b)).abs() < 1e-9);
    }

    #[test]
    fn bad_builds_are_errors() {
        assert_eq!(KpModel::uniform(0.0, 1.0, 1, OperatorRange::Unit, 1.0).unwrap_err(), KpBuildError::GridSize(1));
        assert_eq!(KpModel::uniform(1.0, 1.0, 3, OperatorRange::Unit, 1.0).unwrap_err(), KpBuildError::InputRange);
        assert!(matches!(
            KpModel::with_weights(0.0, 1.0, 3, OperatorRange::Unit, 0.0, vec![1.0; 5]),
            Err(KpBuildError::WeightCount { expected: 6, got: 5 })
        ));
        assert!(matches!(
            KpModel::with_weights(0.0, 1.0, 3, OperatorRange::Unit, 0.0, vec![1.0, 1.0, -1.0, 1.0, 1.0, 1.0]),
            Err(KpBuildError::NegativeOrNonFiniteWeight(2))
        ));
    }
}
