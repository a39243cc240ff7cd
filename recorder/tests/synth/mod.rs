//! Synthetic pipeline traffic for the recorder's tests and benchmark: one tick of every
//! full-rate topic, 64 channels of slow waves with sensor-like noise in the low bits. It
//! compresses 1.5x at zstd level 1, less than a real run (a 10 kHz x 64 `smactl sim`
//! recording: 1.96x), so it is the harder case for the compressor.

use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use sma_wire::{CtrlState, DaqFrame, SimDac, SupplyCmd, SupplyState, MAX_CHANNELS};

/// The five full-rate messages of one tick.
pub struct Tick {
    pub daq: DaqFrame,
    pub cmd: SupplyCmd,
    pub state: CtrlState,
    pub sup: SupplyState,
    pub dac: SimDac,
}

/// A generator of ticks at `rate_hz`.
pub struct Traffic {
    rng: Xoshiro256PlusPlus,
    rate_hz: f64,
    t: Tick,
}

impl Traffic {
    pub fn new(seed: u64, rate_hz: f64) -> Traffic {
        Traffic {
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
            rate_hz,
            t: Tick {
                daq: DaqFrame::zeroed(),
                cmd: SupplyCmd::zeroed(),
                state: CtrlState::zeroed(),
                sup: SupplyState::zeroed(),
                dac: SimDac::zeroed(),
            },
        }
    }

    /// Tick `k`.
    pub fn tick(&mut self, k: u64) -> &Tick {
        let ts = k as f64 / self.rate_hz;
        let t_ns = (ts * 1e9) as u64;
        let t = &mut self.t;
        t.daq.seq = k;
        t.daq.t_sample_ns = t_ns;
        t.daq.t_publish_ns = t_ns + 3_000;
        t.daq.t_s = ts;
        t.daq.n_channels = MAX_CHANNELS as u32;
        t.cmd.seq = k;
        t.cmd.t_sample_ns = t_ns;
        t.cmd.t_ctrl_publish_ns = t_ns + 60_000;
        t.cmd.ch_end = MAX_CHANNELS as u32;
        t.state.seq = k;
        t.state.t_sample_ns = t_ns;
        t.state.compute_ns = 50_000 + self.rng.random_range(0..5_000);
        t.state.ch_end = MAX_CHANNELS as u32;
        t.sup.seq = k;
        t.sup.t_sample_ns = t_ns;
        t.sup.t_apply_ns = t_ns + 70_000;
        t.sup.n_channels = MAX_CHANNELS as u32;
        t.dac.seq = k;
        t.dac.t_apply_ns = t_ns + 70_000;
        for ch in 0..MAX_CHANNELS {
            let ph = std::f64::consts::TAU * (ts + ch as f64 / MAX_CHANNELS as f64);
            let mut n = |scale: f64| scale * (self.rng.random::<f64>() - 0.5);
            let r = 0.010 + 0.004 * ph.sin();
            // the ADC's steps: 16 bits over the pot's and the shunt's ranges
            let q = |v: f64, step: f64| (v / step).round() * step;
            let y = q(r - 0.0004 * ph.cos() + n(2e-6), 5e-7);
            let i = 18.0 + 6.0 * (ph + 0.3).sin();
            t.daq.y_m[ch] = y;
            t.daq.i_meas_a[ch] = q(i + n(0.02), 1e-3);
            t.daq.y_code[ch] = (y * 2e6) as u16;
            t.daq.i_code[ch] = (i * 1000.0) as u16;
            t.cmd.i_cmd_a[ch] = i;
            t.cmd.t_hat_c[ch] = 40.0 + 10.0 * ph.sin() + n(1e-3);
            t.cmd.y_m[ch] = y;
            t.state.r[ch] = r;
            t.state.y[ch] = y;
            t.state.y_hat[ch] = y + n(1e-5);
            t.state.t_hat[ch] = t.cmd.t_hat_c[ch];
            t.state.t_r[ch] = 41.0 + 10.0 * ph.sin();
            t.state.u[ch] = i * i;
            t.state.i_cmd[ch] = i;
            t.state.eps[ch] = n(1e-3);
            t.sup.i_applied_a[ch] = i - 0.1 * (ph + 0.3).cos() + n(1e-3);
            t.sup.v_prog[ch] = i * 0.0167;
            t.dac.v_prog[ch] = i * 0.0167;
        }
        &self.t
    }
}

/// Topic ids of the five full-rate topics in a recorder.
pub struct Topics {
    pub daq: u16,
    pub cmd: u16,
    pub state: u16,
    pub sup: u16,
    pub dac: u16,
}

impl Topics {
    pub fn add(r: &mut sma_recorder::Recorder) -> Topics {
        Topics {
            daq: r.channel::<DaqFrame>("/daq").unwrap(),
            cmd: r.channel::<SupplyCmd>("/supply/cmd").unwrap(),
            state: r.channel::<CtrlState>("/ctrl/state").unwrap(),
            sup: r.channel::<SupplyState>("/supply/state").unwrap(),
            dac: r.channel::<SimDac>("/sim/dac").unwrap(),
        }
    }

    /// Write one tick (five messages).
    pub fn write(&self, r: &mut sma_recorder::Recorder, t: &Tick) {
        let (s, ts) = (t.daq.seq as u32, t.daq.t_sample_ns);
        r.write(self.daq, s, ts, &t.daq).unwrap();
        r.write(self.cmd, s, ts, &t.cmd).unwrap();
        r.write(self.state, s, ts, &t.state).unwrap();
        r.write(self.sup, s, ts, &t.sup).unwrap();
        r.write(self.dac, s, ts, &t.dac).unwrap();
    }
}
