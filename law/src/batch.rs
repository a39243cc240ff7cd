//! The law for many channels at once: [`ControllerBank`].
//!
//! A channel's tick is the same arithmetic on every channel: two passes over its 91 (K = 13)
//! operators, the weights' gradient step with the cell sums the inverse needs, and after the
//! observer the memory's update with the model output. One channel at a time each pass is a
//! chain of dependent additions (every sum runs in Eq. 6 order), so the processor waits on
//! each addition's latency. Here the models of [`LANES`] channels are laid out by operator,
//! the lanes of one operator side by side, and each pass runs on all lanes at once: the same
//! additions in the same order per channel, so every lane computes what
//! [`ChannelController`] computes for that channel, bit for bit, and the chains of the lanes
//! fill the SIMD registers instead of waiting on each other. The passes are compiled for
//! AVX-512 and AVX2 besides the portable build, and the processor's best is picked when the
//! bank is built.
//!
//! The thermal law (a division and a square root per channel, whose latencies one channel
//! after another would wait out) runs on all lanes at once too. The rest of a tick (the
//! harmonic correction, the inverse's search in its cell, the feedback, the supply inversion
//! and the observer) branches per channel and runs per lane, on the same code as
//! [`ChannelController`] (`controller::Lane`), reading the lane's operators where they lie.
//! What every channel of a tick shares is computed once: the reference's value where it is
//! the same on every channel, and the cosines and sines of the harmonic correction.
//!
//! Floating point is not reassociated anywhere (Rust never fuses or reorders additions
//! unless told), which is what keeps the batch equal to the scalar law.

use crate::controller::{heating, reference_freqs, ChannelController, Lane, LawParams, ModelView, Phases, TickInput, TickOutput};
use crate::kp::{inverse2_in, inverse_in, Geom, KpModel, OperatorRange, K_MAX};
use crate::reference::Reference;

/// Channels laid side by side in one block: two AVX-512 registers of f64 (four of AVX2),
/// two independent chains per sum, which hides an addition's latency (8 lanes measured 10 %
/// slower, 32 about 5 % faster at twice the padding).
pub const LANES: usize = 16;

type Lanes = [f64; LANES];

/// The instruction set the operator passes run on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Simd {
    /// 512-bit registers (AVX-512F).
    Avx512,
    /// 256-bit registers (AVX2).
    Avx2,
    /// Whatever the build's target has (SSE2 on a generic x86-64 build).
    Portable,
}

impl Simd {
    /// The best this processor runs.
    pub fn detect() -> Simd {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Simd::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                return Simd::Avx2;
            }
        }
        Simd::Portable
    }

    /// Whether this processor runs it.
    pub fn available(self) -> bool {
        match self {
            Simd::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Simd::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(target_arch = "x86_64")]
            Simd::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }
}

/// The KP models of one block's lanes, by operator (Eq. 6 order), and what the first pass
/// leaves for the inverses.
#[derive(Debug, Clone)]
struct Soa {
    geom: Geom,
    grid: [f64; K_MAX],
    inv_a: f64,
    range: OperatorRange,
    bias: Lanes,
    /// Weight of operator n on lane l: `w[n][l]`.
    w: Vec<Lanes>,
    /// Ridge position of operator n on lane l.
    p: Vec<Lanes>,
    /// Rise of each lane's memory across each grid cell (after the weights' step).
    rise: [Lanes; K_MAX],
    /// Each lane's output at s_min.
    y_lo: Lanes,
    /// Sum of each lane's weights in Eq. 6 order.
    stroke: Lanes,
    /// Scratch of the update: `ramp(t - s_j)` per grid point.
    ramps: [Lanes; K_MAX],
    /// Each lane's thermal law: alpha_m, alpha, beta, u_max (idle lanes: 0, 0, 1, 0).
    law: [Lanes; 4],
}

/// The thermal law on every lane: heating and current from the estimates `t_hat`, the
/// targets `t_r` and their rates `dt_r` (`controller::heating` and its square root).
#[inline(always)]
fn thermal_lanes(law: &[Lanes; 4], t_hat: &Lanes, t_r: &Lanes, dt_r: &Lanes) -> (Lanes, Lanes) {
    let [am, al, be, um] = law;
    let mut u = [0.0; LANES];
    let mut i = [0.0; LANES];
    for l in 0..LANES {
        u[l] = heating(am[l], al[l], be[l], um[l], t_hat[l], t_r[l], dt_r[l]);
    }
    for l in 0..LANES {
        i[l] = u[l].sqrt();
    }
    (u, i)
}

/// Lane-wise arithmetic on [`Lanes`]: each is one loop of [`LANES`] with nothing but the
/// operation in it, the shape the compiler turns into one SIMD instruction (or two on
/// AVX2). Each lane computes exactly what the scalar law's expression computes.
mod v {
    use super::{Lanes, LANES};

    #[inline(always)]
    pub fn splat(x: f64) -> Lanes {
        [x; LANES]
    }
    #[inline(always)]
    pub fn add(a: Lanes, b: Lanes) -> Lanes {
        let mut r = a;
        for l in 0..LANES {
            r[l] = a[l] + b[l];
        }
        r
    }
    #[inline(always)]
    pub fn sub(a: Lanes, b: Lanes) -> Lanes {
        let mut r = a;
        for l in 0..LANES {
            r[l] = a[l] - b[l];
        }
        r
    }
    #[inline(always)]
    pub fn mul(a: Lanes, b: Lanes) -> Lanes {
        let mut r = a;
        for l in 0..LANES {
            r[l] = a[l] * b[l];
        }
        r
    }
    /// `x.clamp(lo, hi)` for `lo <= hi`, as two selects (the same result for every input,
    /// NaN included: a NaN passes both compares and stays NaN).
    #[inline(always)]
    pub fn clamp(x: Lanes, lo: Lanes, hi: Lanes) -> Lanes {
        let mut r = x;
        for l in 0..LANES {
            r[l] = if x[l] < lo[l] { lo[l] } else { x[l] };
        }
        for l in 0..LANES {
            r[l] = if r[l] > hi[l] { hi[l] } else { r[l] };
        }
        r
    }
}

impl Soa {
    /// The weights' step `w <- clamp(w + g phi, 0, w_max)` on every lane, with the cell rises
    /// of the stepped model and the sum of its weights, in one pass (`KpModel::step_weights`,
    /// `KpModel::cells` and the feedback's stroke, in their orders).
    #[inline(always)]
    fn adapt_and_sum<const SIGNED: bool>(&mut self, g: &Lanes, w_max: &Lanes) {
        let k = self.geom.k;
        let span = v::splat(self.geom.span);
        let (zero, one) = (v::splat(0.0), v::splat(1.0));
        let (g, w_max) = (*g, *w_max);
        let rise = &mut self.rise[..k];
        rise.fill(zero);
        // operator n's weight step, with the stroke's and y_lo's terms; gives the weight
        // times the span (with operators on [0, 1] the span is 1 and w * 1 is w)
        #[inline(always)]
        fn step<const SIGNED: bool>(w: &mut Lanes, p: Lanes, g: Lanes, w_max: Lanes, span: Lanes, sums: &mut [Lanes; 2]) -> Lanes {
            let phi = if SIGNED { v::sub(v::mul(v::splat(2.0), p), v::splat(1.0)) } else { p };
            let wn = v::clamp(v::add(*w, v::mul(g, phi)), v::splat(0.0), w_max);
            *w = wn;
            sums[0] = v::add(sums[0], wn);
            if SIGNED {
                sums[1] = v::add(sums[1], v::mul(wn, v::splat(-1.0)));
            }
            if SIGNED {
                v::mul(wn, span)
            } else {
                wn
            }
        }
        // the stroke and y_lo
        let mut sums = [zero, self.bias];
        let mut n = 0;
        for i in 0..k {
            // the diagonal operator (i, i) falls and rises in cell i
            let p = self.p[n];
            let ws = step::<SIGNED>(&mut self.w[n], p, g, w_max, span, &mut sums);
            let mut own = v::add(rise[i], v::mul(ws, p));
            own = v::add(own, v::mul(ws, v::sub(one, p)));
            n += 1;
            // operators (i, j > i) fall in cell i and rise in cell j
            for r in &mut rise[i + 1..k] {
                let p = self.p[n];
                let ws = step::<SIGNED>(&mut self.w[n], p, g, w_max, span, &mut sums);
                own = v::add(own, v::mul(ws, p));
                *r = v::add(*r, v::mul(ws, v::sub(one, p)));
                n += 1;
            }
            rise[i] = own;
        }
        let [stroke, mut y_lo] = sums;
        if !SIGNED {
            // with operators on [0, 1] every term of the scalar's sum is +0
            y_lo = v::add(y_lo, zero);
        }
        self.y_lo = y_lo;
        self.stroke = stroke;
    }

    /// Every lane's memory brought to input `t` (clamped to the grid), returning the model
    /// output and `F^T F` per lane (`KpModel::update_with_norm`, in its order).
    #[inline(always)]
    fn update<const SIGNED: bool>(&mut self, t: &Lanes) -> (Lanes, Lanes) {
        let k = self.geom.k;
        let span = v::splat(self.geom.span);
        let (zero, one, two) = (v::splat(0.0), v::splat(1.0), v::splat(2.0));
        let t = v::clamp(*t, v::splat(self.geom.s_min), v::splat(self.geom.s_max));
        let inv_a = v::splat(self.inv_a);
        let ramps = &mut self.ramps[..k];
        for (r, g) in ramps.iter_mut().zip(&self.grid) {
            *r = v::clamp(v::mul(v::sub(t, v::splat(*g)), inv_a), zero, one);
        }
        let mut y = self.bias;
        let mut sum_w = zero;
        let mut ff = zero;
        let mut n = 0;
        for i in 0..k {
            let hi = ramps[i];
            for lo in &ramps[i..k] {
                let w = self.w[n];
                let q = v::clamp(self.p[n], *lo, hi);
                self.p[n] = q;
                if SIGNED {
                    y = v::add(y, v::mul(v::mul(w, q), span));
                    sum_w = v::add(sum_w, w);
                } else {
                    // span 1; and the sum of the weights only enters as 0 x sum (+0, the
                    // weights being finite and >= 0), added below
                    y = v::add(y, v::mul(w, q));
                }
                let phi = if SIGNED { v::sub(v::mul(two, q), one) } else { q };
                ff = v::add(ff, v::mul(phi, phi));
                n += 1;
            }
        }
        if SIGNED {
            (v::add(y, v::mul(v::splat(-1.0), sum_w)), ff)
        } else {
            (v::add(y, zero), ff)
        }
    }
}

// The passes compiled for each instruction set; which one runs is decided once per bank.
macro_rules! passes {
    ($adapt:ident, $update:ident, $law:ident, $feat:literal) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $feat)]
        unsafe fn $adapt(s: &mut Soa, g: &Lanes, w_max: &Lanes) {
            match s.range {
                OperatorRange::Unit => s.adapt_and_sum::<false>(g, w_max),
                OperatorRange::Signed => s.adapt_and_sum::<true>(g, w_max),
            }
        }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $feat)]
        unsafe fn $update(s: &mut Soa, t: &Lanes) -> (Lanes, Lanes) {
            match s.range {
                OperatorRange::Unit => s.update::<false>(t),
                OperatorRange::Signed => s.update::<true>(t),
            }
        }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $feat)]
        unsafe fn $law(law: &[Lanes; 4], t_hat: &Lanes, t_r: &Lanes, dt_r: &Lanes) -> (Lanes, Lanes) {
            thermal_lanes(law, t_hat, t_r, dt_r)
        }
    };
}
passes!(adapt_avx512, update_avx512, law_avx512, "avx512f");
passes!(adapt_avx2, update_avx2, law_avx2, "avx2");

impl Soa {
    fn adapt_on(&mut self, simd: Simd, g: &Lanes, w_max: &Lanes) {
        match simd {
            // SAFETY: a bank only holds a `Simd` its processor runs (`Simd::available`)
            #[cfg(target_arch = "x86_64")]
            Simd::Avx512 => unsafe { adapt_avx512(self, g, w_max) },
            #[cfg(target_arch = "x86_64")]
            Simd::Avx2 => unsafe { adapt_avx2(self, g, w_max) },
            _ => match self.range {
                OperatorRange::Unit => self.adapt_and_sum::<false>(g, w_max),
                OperatorRange::Signed => self.adapt_and_sum::<true>(g, w_max),
            },
        }
    }

    fn thermal_on(&self, simd: Simd, t_hat: &Lanes, t_r: &Lanes, dt_r: &Lanes) -> (Lanes, Lanes) {
        match simd {
            // SAFETY: as in `adapt_on`
            #[cfg(target_arch = "x86_64")]
            Simd::Avx512 => unsafe { law_avx512(&self.law, t_hat, t_r, dt_r) },
            #[cfg(target_arch = "x86_64")]
            Simd::Avx2 => unsafe { law_avx2(&self.law, t_hat, t_r, dt_r) },
            _ => thermal_lanes(&self.law, t_hat, t_r, dt_r),
        }
    }

    fn update_on(&mut self, simd: Simd, t: &Lanes) -> (Lanes, Lanes) {
        match simd {
            // SAFETY: as in `adapt_on`
            #[cfg(target_arch = "x86_64")]
            Simd::Avx512 => unsafe { update_avx512(self, t) },
            #[cfg(target_arch = "x86_64")]
            Simd::Avx2 => unsafe { update_avx2(self, t) },
            _ => match self.range {
                OperatorRange::Unit => self.update::<false>(t),
                OperatorRange::Signed => self.update::<true>(t),
            },
        }
    }
}

/// One lane's model as the law reads it after the first pass.
struct LaneView<'a> {
    soa: &'a Soa,
    l: usize,
}

impl ModelView for LaneView<'_> {
    #[inline]
    fn inverse(&self, r: f64) -> f64 {
        let (s, l) = (self.soa, self.l);
        inverse_in(&s.geom, |c| s.rise[c][l], s.y_lo[l], r, |n| (s.w[n][l], s.p[n][l]))
    }
    #[inline]
    fn inverse2(&self, r1: f64, r2: f64) -> (f64, f64) {
        let (s, l) = (self.soa, self.l);
        inverse2_in(&s.geom, |c| s.rise[c][l], s.y_lo[l], r1, r2, |n| (s.w[n][l], s.p[n][l]))
    }
    #[inline]
    fn stroke(&self) -> f64 {
        self.soa.stroke[self.l] * self.soa.geom.span
    }
}

/// Up to [`LANES`] channels that share a KP grid.
#[derive(Debug, Clone)]
struct Block {
    /// The used lanes' laws (the rest of the block's lanes are idle padding).
    lanes: Vec<Lane>,
    soa: Soa,
}

impl Block {
    fn new(kp: &KpModel) -> Block {
        let n = kp.n();
        Block {
            lanes: Vec::with_capacity(LANES),
            soa: Soa {
                geom: kp.geom(),
                grid: kp.grid,
                inv_a: kp.inv_a,
                range: kp.range(),
                bias: [0.0; LANES],
                w: vec![[0.0; LANES]; n],
                p: vec![[0.0; LANES]; n],
                rise: [[0.0; LANES]; K_MAX],
                y_lo: [0.0; LANES],
                stroke: [0.0; LANES],
                ramps: [[0.0; LANES]; K_MAX],
                law: [[0.0; LANES], [0.0; LANES], [1.0; LANES], [0.0; LANES]],
            },
        }
    }

    /// Put a channel's law and model into lane `l`.
    fn set(&mut self, l: usize, lane: Lane, kp: &KpModel) {
        for (n, (w, p)) in kp.weights().iter().zip(kp.memory()).enumerate() {
            self.soa.w[n][l] = *w;
            self.soa.p[n][l] = *p;
        }
        self.soa.bias[l] = kp.bias();
        let law = &mut self.soa.law;
        (law[0][l], law[1][l], law[2][l], law[3][l]) = (lane.p.alpha_m, lane.p.alpha, lane.p.beta, lane.u_max());
        if l == self.lanes.len() {
            self.lanes.push(lane);
        } else {
            self.lanes[l] = lane;
        }
    }

    /// Lane `l`'s channel as a controller of its own (allocates).
    fn controller(&self, l: usize) -> ChannelController {
        let s = &self.soa;
        let lane = self.lanes[l].clone();
        let w = s.w.iter().map(|x| x[l]).collect();
        let mut kp = KpModel::with_weights(s.geom.s_min, s.geom.s_max, s.geom.k, s.range, s.bias[l], w)
            .expect("a lane's model was a valid model and its weights stay projected");
        for (q, x) in kp.p.iter_mut().zip(&s.p) {
            *q = x[l];
        }
        kp.last_input = lane.t_hat.clamp(s.geom.s_min, s.geom.s_max);
        ChannelController::from_parts(lane, kp)
    }
}

/// The reference's values at the few times a tick asks for, where it is the same on every
/// channel (every reference but the travelling wave).
struct RefMemo {
    t: [u64; 4],
    v: [f64; 4],
    n: usize,
}

impl RefMemo {
    fn new() -> Self {
        RefMemo { t: [0; 4], v: [0.0; 4], n: 0 }
    }

    #[inline]
    fn get(&mut self, t: f64, value: impl FnOnce() -> f64) -> f64 {
        let bits = t.to_bits();
        let n = self.n.min(4);
        if let Some(i) = self.t[..n].iter().position(|&b| b == bits) {
            return self.v[i];
        }
        let v = value();
        let slot = self.n % 4;
        self.t[slot] = bits;
        self.v[slot] = v;
        self.n += 1;
        v
    }
}

/// Fewest channels a block runs with: below it the operator passes over all [`LANES`]
/// lanes cost more than running the channels one at a time. Measured with the default
/// controller on the 2-vCPU VM: a block with every lane in use 1.13-1.26 us a tick, a lone
/// channel 0.36 us, three 1.09 us, four 1.44 us; so from four channels a block is cheaper,
/// and such few channels run as [`ChannelController`]s.
pub const MIN_LANES: usize = 4;

/// Consecutive channels of a bank: a block of lanes, or one channel on its own.
#[derive(Debug, Clone)]
enum Group {
    Lanes(Box<Block>),
    Single(Box<ChannelController>),
}

impl Group {
    fn lane(&self, l: usize) -> &Lane {
        match self {
            Group::Lanes(b) => &b.lanes[l],
            Group::Single(c) => c.lane(),
        }
    }
}

/// The controllers of many channels, run a block of [`LANES`] at a time. Built from
/// per-channel controllers (any mix of parameters; channels whose KP grids differ go into
/// different blocks, and fewer than [`MIN_LANES`] left over run one at a time) and equal to
/// running each of them on its own.
#[derive(Debug, Clone)]
pub struct ControllerBank {
    first: usize,
    groups: Vec<Group>,
    /// (group, lane) of each channel.
    at: Vec<(usize, usize)>,
    simd: Simd,
    trig: Phases,
}

impl ControllerBank {
    /// A bank of `ctrls`, the first being channel `first` of the reference (the channel index
    /// a [`Reference::Wave`] is evaluated at), on the processor's best instruction set.
    pub fn new(first: usize, ctrls: Vec<ChannelController>) -> Self {
        Self::with_simd(first, ctrls, Simd::detect())
    }

    /// [`ControllerBank::new`] on a given instruction set; one the processor lacks falls back
    /// to [`Simd::Portable`].
    pub fn with_simd(first: usize, ctrls: Vec<ChannelController>, simd: Simd) -> Self {
        let simd = if simd.available() { simd } else { Simd::Portable };
        // runs of up to LANES consecutive channels on one grid
        let mut runs: Vec<Vec<ChannelController>> = Vec::new();
        for c in ctrls {
            let same = runs
                .last()
                .is_some_and(|r| r.len() < LANES && r[0].model().geom() == c.model().geom() && r[0].model().range() == c.model().range());
            if !same {
                runs.push(Vec::with_capacity(LANES));
            }
            runs.last_mut().expect("pushed").push(c);
        }
        let mut groups = Vec::new();
        let mut at = Vec::new();
        for run in runs {
            if run.len() < MIN_LANES {
                for c in run {
                    at.push((groups.len(), 0));
                    groups.push(Group::Single(Box::new(c)));
                }
            } else {
                let mut b = Block::new(run[0].model());
                for (l, c) in run.into_iter().enumerate() {
                    let (lane, kp) = c.into_parts();
                    b.set(l, lane, &kp);
                    at.push((groups.len(), l));
                }
                groups.push(Group::Lanes(Box::new(b)));
            }
        }
        ControllerBank { first, groups, at, simd, trig: Phases::default() }
    }

    /// The instruction set the operator passes run on.
    pub fn simd(&self) -> Simd {
        self.simd
    }

    /// Number of channels.
    pub fn len(&self) -> usize {
        self.at.len()
    }

    /// True without channels.
    pub fn is_empty(&self) -> bool {
        self.at.is_empty()
    }

    /// Number of channels that run in blocks of lanes (the rest run one at a time).
    pub fn batched(&self) -> usize {
        self.groups
            .iter()
            .map(|g| match g {
                Group::Lanes(b) => b.lanes.len(),
                Group::Single(_) => 0,
            })
            .sum()
    }

    fn lane(&self, i: usize) -> &Lane {
        let (g, l) = self.at[i];
        self.groups[g].lane(l)
    }

    /// Channel `i`'s (counted from the bank's first) parameters.
    pub fn params(&self, i: usize) -> &LawParams {
        &self.lane(i).p
    }

    /// Channel `i`'s temperature estimate.
    pub fn t_hat(&self, i: usize) -> f64 {
        self.lane(i).t_hat
    }

    /// Channel `i`'s model prediction.
    pub fn y_hat(&self, i: usize) -> f64 {
        self.lane(i).y_hat
    }

    /// Number of weights of channel `i`.
    pub fn weight_count(&self, i: usize) -> usize {
        match &self.groups[self.at[i].0] {
            Group::Lanes(b) => b.soa.w.len(),
            Group::Single(c) => c.model().n(),
        }
    }

    /// Copy channel `i`'s weights (Eq. 6 order) into `out` (`weight_count(i)` long).
    /// Allocation-free.
    pub fn weights_into(&self, i: usize, out: &mut [f64]) {
        let (g, l) = self.at[i];
        match &self.groups[g] {
            Group::Lanes(b) => {
                for (o, w) in out.iter_mut().zip(&b.soa.w) {
                    *o = w[l];
                }
            }
            Group::Single(c) => out.copy_from_slice(c.model().weights()),
        }
    }

    /// Channel `i` as a controller of its own, weights, memory and state (allocates).
    pub fn controller(&self, i: usize) -> ChannelController {
        let (g, l) = self.at[i];
        match &self.groups[g] {
            Group::Lanes(b) => b.controller(l),
            Group::Single(c) => (**c).clone(),
        }
    }

    /// Every channel as a controller of its own (allocates).
    pub fn controllers(&self) -> Vec<ChannelController> {
        (0..self.len()).map(|i| self.controller(i)).collect()
    }

    /// Replace channel `i`'s controller (a warm start). Where its KP grid is not its block's,
    /// the bank is laid out anew (allocates).
    pub fn replace(&mut self, i: usize, c: ChannelController) {
        let (g, l) = self.at[i];
        match &mut self.groups[g] {
            Group::Single(s) => **s = c,
            Group::Lanes(b) if b.soa.geom == c.model().geom() && b.soa.range == c.model().range() => {
                let (lane, kp) = c.into_parts();
                b.set(l, lane, &kp);
            }
            Group::Lanes(_) => {
                let mut all = self.controllers();
                all[i] = c;
                *self = ControllerBank::with_simd(self.first, all, self.simd);
            }
        }
    }

    /// One tick of every channel at time `t`: measured displacements `y` and currents
    /// `i_meas` in, each channel's tick out (all three indexed from the bank's first
    /// channel). The same as [`ChannelController::tick`] on each channel. Allocation-free.
    pub fn tick(&mut self, y: &[f64], i_meas: &[f64], reference: &Reference, t: f64, out: &mut [TickOutput]) {
        let freqs = reference_freqs(reference);
        let shared = reference.same_for_every_channel();
        let mut memo = RefMemo::new();
        let mut ch = 0;
        for g in &mut self.groups {
            let b = match g {
                Group::Single(c) => {
                    out[ch] = c.tick(y[ch], i_meas[ch], reference, t, self.first + ch);
                    ch += 1;
                    continue;
                }
                Group::Lanes(b) => b,
            };
            let used = b.lanes.len();
            let mut g = [0.0; LANES];
            let mut w_max = [1.0; LANES];
            let mut eps = [0.0; LANES];
            for (l, lane) in b.lanes.iter().enumerate() {
                if let Some((e, gl)) = lane.gain(y[ch + l], freqs) {
                    (eps[l], g[l]) = (e, gl);
                }
                w_max[l] = lane.p.theta_max;
            }
            b.soa.adapt_on(self.simd, &g, &w_max);
            // per lane: the targets
            let mut xs = [TickInput { y: 0.0, i_meas: 0.0, r: 0.0, r_preview: 0.0, r_preview_next: 0.0, t, freqs }; LANES];
            let (mut t_hat, mut t_r, mut dt_r) = ([0.0; LANES], [0.0; LANES], [0.0; LANES]);
            for (l, lane) in b.lanes.iter_mut().enumerate() {
                let c = ch + l;
                let abs = self.first + c;
                let x = lane.input(y[c], i_meas[c], t, freqs, |ts| {
                    if shared {
                        memo.get(ts, || reference.value(ts, abs))
                    } else {
                        reference.value(ts, abs)
                    }
                });
                (t_r[l], dt_r[l]) = lane.target(&x, &LaneView { soa: &b.soa, l }, &mut self.trig);
                t_hat[l] = lane.t_hat;
                xs[l] = x;
            }
            // on all lanes at once: the thermal law (a division and a square root, whose
            // latencies one lane after another would wait out)
            let (u, i_want) = b.soa.thermal_on(self.simd, &t_hat, &t_r, &dt_r);
            // per lane: the supply inversion and the observer
            let mut t_next = [0.0; LANES];
            for (l, lane) in b.lanes.iter_mut().enumerate() {
                out[ch + l] = lane.finish(&xs[l], eps[l], t_r[l], u[l], i_want[l]);
                t_next[l] = lane.t_hat;
            }
            let (y_hat, ff) = b.soa.update_on(self.simd, &t_next);
            for (l, lane) in b.lanes.iter_mut().enumerate() {
                (lane.y_hat, lane.ff) = (y_hat[l], ff[l]);
            }
            ch += used;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::comp::Compensation;

    /// Every field's bits (a missing sample's NaN equals itself).
    fn bits(o: &TickOutput) -> [u64; 8] {
        [o.r, o.y, o.y_hat, o.t_hat, o.t_r, o.u, o.i_cmd, o.eps].map(f64::to_bits)
    }

    fn bank_and_scalars(n: usize, simd: Simd, range: OperatorRange) -> (ControllerBank, Vec<ChannelController>) {
        let ctrls: Vec<ChannelController> = (0..n)
            .map(|ch| {
                let mut p = LawParams { dt: 1e-3, comp: Compensation::product(), ..LawParams::default() };
                // channels that differ, as calibrated channels do
                p.alpha *= 1.0 + 0.05 * ch as f64;
                p.gamma = 10.0 + ch as f64;
                // every other channel's model learns at its own gain on periodic references
                p.comp.harmonic_gamma = (ch % 2 == 1).then_some(40.0 + ch as f64);
                p.kp.range = range;
                ChannelController::new(p).unwrap()
            })
            .collect();
        (ControllerBank::with_simd(0, ctrls.clone(), simd), ctrls)
    }

    #[test]
    fn every_instruction_set_commands_what_each_channel_alone_commands_bit_for_bit() {
        let r = Reference::Wave { offset: 0.006, amplitude: 0.002, freq_hz: 3.0, phase_step_rad: 0.4 };
        for simd in [Simd::Portable, Simd::Avx2, Simd::Avx512] {
            for range in [OperatorRange::Unit, OperatorRange::Signed] {
                // 19 channels: a full block and three that run on their own
                let n = 19;
                let (mut bank, mut ctrls) = bank_and_scalars(n, simd, range);
                let mut out = vec![TickOutput::default(); n];
                for k in 0..3000 {
                    let t = k as f64 * 1e-3;
                    // each channel's own plausible measurement, some missing
                    let y: Vec<f64> = (0..n)
                        .map(|c| {
                            if (k + c) % 101 == 0 {
                                f64::NAN
                            } else {
                                ctrls[c].y_hat() * (1.05 + 0.01 * c as f64) + 1e-4 * (9.0 * t).sin()
                            }
                        })
                        .collect();
                    let i: Vec<f64> = (0..n).map(|c| 5.0 + c as f64).collect();
                    bank.tick(&y, &i, &r, t, &mut out);
                    for c in 0..n {
                        let o = ctrls[c].tick(y[c], i[c], &r, t, c);
                        assert_eq!(bits(&out[c]), bits(&o), "{simd:?} {range:?} tick {k} channel {c}: {:?} {o:?}", out[c]);
                    }
                }
                // and the state read back is the channels' own
                for (c, s) in ctrls.iter().enumerate() {
                    let b = bank.controller(c);
                    assert_eq!(b.model(), s.model(), "channel {c}");
                    assert_eq!(b.t_hat().to_bits(), s.t_hat().to_bits());
                }
            }
        }
    }

    #[test]
    fn a_warm_start_on_another_grid_lays_the_bank_out_anew() {
        let n = 12;
        let (mut bank, mut ctrls) = bank_and_scalars(n, Simd::detect(), OperatorRange::Unit);
        assert_eq!((bank.groups.len(), bank.batched()), (1, 12));
        let p = *bank.params(6);
        let other = KpModel::uniform(-5.0, 70.0, 9, OperatorRange::Unit, 1e-4).unwrap();
        let c = ChannelController::with_model(p, other.clone()).unwrap();
        bank.replace(6, c.clone());
        ctrls[6] = c;
        // channels 0-5 and 7-11 on the 13-point grid, 6 on the 9-point one alone
        assert_eq!((bank.groups.len(), bank.batched()), (3, 11));
        assert_eq!(bank.weight_count(6), other.n());
        let mut out = vec![TickOutput::default(); n];
        let r = Reference::Constant { value: 0.005 };
        for k in 0..200 {
            let t = k as f64 * 1e-3;
            bank.tick(&[0.004; 12], &[1.0; 12], &r, t, &mut out);
            for (c, s) in ctrls.iter_mut().enumerate() {
                assert_eq!(bits(&out[c]), bits(&s.tick(0.004, 1.0, &r, t, c)), "tick {k} channel {c}");
            }
        }
    }
}
