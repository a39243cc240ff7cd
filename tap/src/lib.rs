//! sma-tap: every service of a running pipeline, read without holding the loop back.
//!
//! logger-proc and bridge-proc both need the same thing from a run: a subscriber on each
//! service (DAQ frames, commands, controller state, supply state, the DAC echo, the
//! simulated rig's truth, every health service), drained on their own schedule into
//! [`Handoff`] batches that a non-real-time thread turns into a file or a network stream.
//! Subscribers are polled (no publisher ever wakes a tap), the services' safe overflow means
//! a slow tap loses its oldest samples instead of blocking a publisher, and every sample is
//! accounted for by its `seq`, so what was lost is counted, never silent.

use serde::Serialize;
use sma_ipc::{IpcError, Subscriber, Transport};
use sma_recorder::batch::{Handoff, Kind};
use sma_runtime::LoopStats;
use sma_settings::Config;
use sma_wire::{names, CtrlState, DaqFrame, Health, SimDac, SimTruth, SupplyCmd, SupplyState};
use std::collections::BTreeMap;

/// Sample and gap counts of one service, per publishing instance.
#[derive(Debug, Clone, Serialize)]
pub struct Account {
    /// The service's name.
    pub service: String,
    /// Samples taken.
    pub samples: u64,
    /// Samples that never arrived (by seq).
    pub gaps: u64,
    #[serde(skip)]
    last: Vec<Option<u64>>,
}

impl Account {
    /// A service with `publishers` publishing instances.
    pub fn new(service: &str, publishers: usize) -> Self {
        Account { service: service.to_string(), samples: 0, gaps: 0, last: vec![None; publishers.max(1)] }
    }

    /// Sample `seq` of publisher `publisher` arrived.
    #[inline]
    pub fn see(&mut self, publisher: usize, seq: u64) {
        self.samples += 1;
        if seq == u64::MAX {
            return; // a write that answers no tick (supply-proc's 0 A writes)
        }
        let idx = publisher.min(self.last.len() - 1);
        let slot = &mut self.last[idx];
        match *slot {
            Some(l) if seq > l + 1 => self.gaps += seq - l - 1,
            None => self.gaps += seq, // ticks 0..seq never arrived
            _ => {}
        }
        *slot = Some(seq);
    }
}

/// A fixed grid of polls `every_ns` apart; a late wake-up starts it again from now (no
/// burst of catch-up polls).
pub struct PollGrid {
    next: u64,
    every: u64,
}

impl PollGrid {
    /// Polls `every_ns` apart.
    pub fn new(every_ns: u64) -> PollGrid {
        PollGrid { next: 0, every: every_ns }
    }

    /// Sleep until the next poll is due.
    pub fn sleep(&mut self) {
        self.next = (self.next + self.every).max(sma_os::now_ns());
        sma_os::sleep_until_ns(self.next);
    }
}

/// What a tap subscribes to beyond the services every run has.
#[derive(Debug, Clone)]
pub struct TapSpec {
    /// The DAQ subscriber wakes its owner (`wait_until`): logger-proc keeps pace with
    /// daq-proc frame by frame in lockstep. Otherwise every port is polled.
    pub daq_wakes: bool,
    /// Subscribe to the simulated rig's hidden state (`/sim/truth`).
    pub truth: bool,
    /// Health service leaves to subscribe to (`daq`, `supply`, `ctrl0`, ...).
    pub health_leaves: Vec<String>,
}

impl TapSpec {
    /// The health leaves of the processes every run of `cfg` has: daq, supply and each
    /// controller instance.
    pub fn loop_health_leaves(cfg: &Config) -> Vec<String> {
        let mut v: Vec<String> = vec!["daq".into(), "supply".into()];
        v.extend((0..cfg.ctrl_ranges().len()).map(|i| format!("ctrl{i}")));
        v
    }
}

/// The subscribers of one tap and their accounts.
pub struct Tap<T: Transport> {
    daq: T::Sub<DaqFrame>,
    cmd: T::Sub<SupplyCmd>,
    st: T::Sub<CtrlState>,
    sup: T::Sub<SupplyState>,
    dac: T::Sub<SimDac>,
    truth: Option<T::Sub<SimTruth>>,
    healths: Vec<T::Sub<Health>>,
    health_services: Vec<String>,
    health_topics: Vec<String>,
    acc: Vec<Account>,
    h_acc: Vec<u64>,
    last_daq_seq: Option<u64>,
    f_daq: DaqFrame,
    f_cmd: SupplyCmd,
    f_st: CtrlState,
    f_sup: SupplyState,
    f_dac: SimDac,
    f_truth: SimTruth,
    f_h: Health,
}

impl<T: Transport> Tap<T> {
    /// Subscribe to every service of `cfg`'s run. The DAQ subscription comes last: daq-proc
    /// starts ticking when it counts its subscribers, so every other one must exist by then.
    pub fn open(cfg: &Config, tp: &T, spec: &TapSpec) -> Result<Tap<T>, IpcError> {
        let n_inst = cfg.ctrl_ranges().len();
        let s = |leaf: &str| cfg.ipc.service(leaf);
        let cmd = tp.polled_subscriber::<SupplyCmd>(&s(names::SUPPLY_CMD), n_inst)?;
        let st = tp.polled_subscriber::<CtrlState>(&s(names::CTRL_STATE), n_inst)?;
        let sup = tp.polled_subscriber::<SupplyState>(&s(names::SUPPLY_STATE), 1)?;
        let dac = tp.polled_subscriber::<SimDac>(&s(names::SIM_DAC), 1)?;
        let truth = if spec.truth { Some(tp.polled_subscriber::<SimTruth>(&s(names::SIM_TRUTH), 1)?) } else { None };
        let health_services: Vec<String> = spec.health_leaves.iter().map(|h| s(&format!("{}/{h}", names::HEALTH))).collect();
        let healths = health_services.iter().map(|h| tp.polled_subscriber::<Health>(h, 1)).collect::<Result<Vec<_>, _>>()?;
        let daq = if spec.daq_wakes {
            tp.subscriber::<DaqFrame>(&s(names::DAQ), 1)?
        } else {
            tp.polled_subscriber::<DaqFrame>(&s(names::DAQ), 1)?
        };
        let mut acc = vec![
            Account::new(daq.name(), 1),
            Account::new(cmd.name(), n_inst),
            Account::new(st.name(), n_inst),
            Account::new(sup.name(), 1),
            Account::new(dac.name(), 1),
        ];
        if let Some(t) = &truth {
            acc.push(Account::new(t.name(), 1));
        }
        Ok(Tap {
            h_acc: vec![0; healths.len()],
            health_topics: spec.health_leaves.iter().map(|h| format!("/{}/{h}", names::HEALTH)).collect(),
            daq,
            cmd,
            st,
            sup,
            dac,
            truth,
            healths,
            health_services,
            acc,
            last_daq_seq: None,
            f_daq: DaqFrame::zeroed(),
            f_cmd: SupplyCmd::zeroed(),
            f_st: CtrlState::zeroed(),
            f_sup: SupplyState::zeroed(),
            f_dac: SimDac::zeroed(),
            f_truth: SimTruth::zeroed(),
            f_h: Health::zeroed(),
        })
    }

    /// The DAQ subscriber (to wait on it when it wakes its owner).
    pub fn daq(&self) -> &T::Sub<DaqFrame> {
        &self.daq
    }

    /// The newest DAQ frame's seq taken so far.
    pub fn last_daq_seq(&self) -> Option<u64> {
        self.last_daq_seq
    }

    /// The health topics, in the order of [`Kind::Health`]'s index (`/health/daq`, ...).
    pub fn health_topics(&self) -> &[String] {
        &self.health_topics
    }

    /// Samples lost on every service so far (by seq).
    pub fn gaps(&self) -> u64 {
        self.acc.iter().map(|a| a.gaps).sum()
    }

    /// The accounts of every service, health services last.
    pub fn accounts(&self) -> Vec<Account> {
        let mut acc = self.acc.clone();
        for (svc, c) in self.health_services.iter().zip(&self.h_acc) {
            acc.push(Account { service: svc.clone(), samples: *c, gaps: 0, last: vec![] });
        }
        acc
    }

    /// One poll of a tap's loop: everything waiting into `ho`, the batch handed on when due,
    /// and the poll timed into `stats` (`max dt`: the longest time between two polls, which
    /// shows a tap held back beside its gaps; worst cycle: the longest poll; a DAQ frame
    /// taken counts as a tick). Returns the DAQ frames taken.
    pub fn poll(&mut self, ho: &mut Handoff, stats: &mut LoopStats) -> Result<u64, IpcError> {
        let t_poll = sma_os::now_ns();
        stats.mark(t_poll);
        let got = self.drain(ho, t_poll)?;
        ho.poll_done(sma_os::now_ns());
        stats.worst_cycle_ns = stats.worst_cycle_ns.max(sma_os::now_ns() - t_poll);
        stats.ticks += got;
        Ok(got)
    }

    /// Take everything waiting on every service into `ho` (allocation-free); returns the
    /// DAQ frames taken. `now_ns` stamps the health samples, which carry no sample time.
    pub fn drain(&mut self, ho: &mut Handoff, now_ns: u64) -> Result<u64, IpcError> {
        let mut got = 0;
        while self.daq.take(&mut self.f_daq)? {
            self.acc[0].see(0, self.f_daq.seq);
            ho.push(Kind::Daq, 0, self.f_daq.seq, self.f_daq.t_sample_ns, &self.f_daq);
            got += 1;
        }
        if got > 0 {
            self.last_daq_seq = Some(self.f_daq.seq);
        }
        while self.cmd.take(&mut self.f_cmd)? {
            self.acc[1].see(self.f_cmd.instance as usize, self.f_cmd.seq);
            ho.push(Kind::Cmd, 0, self.f_cmd.seq, self.f_cmd.t_sample_ns, &self.f_cmd);
        }
        while self.st.take(&mut self.f_st)? {
            self.acc[2].see(self.f_st.instance as usize, self.f_st.seq);
            ho.push(Kind::State, 0, self.f_st.seq, self.f_st.t_sample_ns, &self.f_st);
        }
        while self.sup.take(&mut self.f_sup)? {
            self.acc[3].see(0, self.f_sup.seq);
            ho.push(Kind::Sup, 0, self.f_sup.seq, self.f_sup.t_sample_ns, &self.f_sup);
        }
        while self.dac.take(&mut self.f_dac)? {
            self.acc[4].see(0, self.f_dac.seq);
            ho.push(Kind::Dac, 0, self.f_dac.seq, self.f_dac.t_apply_ns, &self.f_dac);
        }
        if let Some(truth) = &self.truth {
            while truth.take(&mut self.f_truth)? {
                self.acc[5].see(0, self.f_truth.seq);
                ho.push(Kind::Truth, 0, self.f_truth.seq, self.f_truth.t_sample_ns, &self.f_truth);
            }
        }
        for (i, h) in self.healths.iter().enumerate() {
            while h.take(&mut self.f_h)? {
                self.h_acc[i] += 1;
                ho.push(Kind::Health, i as u8, self.f_h.ticks, now_ns, &self.f_h);
            }
        }
        Ok(got)
    }
}

/// A run's metadata, as a recording's `recording` record holds it: the config, software,
/// host, and both clocks at the start (log times are CLOCK_MONOTONIC; recovery relates them
/// to the file's mtime).
pub fn run_metadata(cfg: &Config) -> BTreeMap<String, String> {
    let mut meta = BTreeMap::new();
    meta.insert("config_toml".to_string(), cfg.to_toml());
    meta.insert("config_source".to_string(), cfg.source.clone());
    meta.insert("software".to_string(), format!("sma-control {}", env!("CARGO_PKG_VERSION")));
    meta.insert("host".to_string(), nix::unistd::gethostname().map(|h| h.to_string_lossy().into_owned()).unwrap_or_default());
    meta.insert("channels".to_string(), cfg.run.channels.to_string());
    meta.insert("rate_hz".to_string(), cfg.run.rate_hz.to_string());
    meta.insert("clock".to_string(), format!("{:?}", cfg.run.clock).to_lowercase());
    meta.insert("monotonic_ns_at_start".to_string(), sma_os::now_ns().to_string());
    let unix = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
    meta.insert("unix_ns_at_start".to_string(), unix.to_string());
    meta
}
