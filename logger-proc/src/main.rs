//! logger-proc: subscribes to every service of the pipeline and accounts for every sample by
//! `seq`: per service (and per publishing instance) it counts samples and sequence gaps.
//! Gaps are counted and reported, never silent. It runs at normal priority and never slows
//! the loop: its subscriber queues overflow (and show up as gaps) rather than block a
//! publisher. (The MCAP writer builds on this.)

use clap::Parser;
use serde::Serialize;
use shared::ipc::{self, names, In};
use shared::proc::{CommonArgs, HealthPub, LoopStats};
use shared::wire::{role, CtrlState, DaqFrame, Health, SimDac, SupplyCmd, SupplyState};
use std::process::ExitCode;
use std::time::Duration;

#[global_allocator]
static A: shared::alloc::Counting = shared::alloc::Counting;

#[derive(Parser)]
#[command(name = "logger-proc", about = "Recorder process of the SMA pipeline")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

/// Sample and gap counts of one service, per publishing instance.
#[derive(Debug, Clone, Serialize)]
struct Account {
    service: String,
    samples: u64,
    gaps: u64,
    #[serde(skip)]
    last: Vec<Option<u64>>,
}

impl Account {
    fn new(service: &str, publishers: usize) -> Self {
        Account { service: service.to_string(), samples: 0, gaps: 0, last: vec![None; publishers.max(1)] }
    }
    #[inline]
    fn see(&mut self, publisher: usize, seq: u64) {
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

#[derive(Serialize)]
struct Summary {
    role: &'static str,
    stats: LoopStats,
    services: Vec<Account>,
}

fn run() -> Result<(), String> {
    let args = Args::parse();
    let cfg = args.common.load()?;
    ipc::install_signal_handlers();
    let node = ipc::node(&cfg.ipc, "logger-proc").map_err(|e| e.to_string())?;
    let n_inst = cfg.ctrl_ranges().len();
    let s = |leaf: &str| cfg.ipc.service(leaf);
    let e = |e: shared::ipc::IpcError| e.to_string();
    // daq last: daq-proc starts ticking when it sees this subscriber, so every other
    // subscription must already exist by then
    let cmd = In::<SupplyCmd>::open(&node, &s(names::SUPPLY_CMD), n_inst).map_err(e)?;
    let st = In::<CtrlState>::open(&node, &s(names::CTRL_STATE), n_inst).map_err(e)?;
    let sup = In::<SupplyState>::open(&node, &s(names::SUPPLY_STATE), 1).map_err(e)?;
    let dac = In::<SimDac>::open(&node, &s(names::SIM_DAC), 1).map_err(e)?;
    let mut health_names: Vec<String> = vec!["daq".into(), "supply".into()];
    health_names.extend((0..n_inst).map(|i| format!("ctrl{i}")));
    let healths: Vec<In<Health>> = health_names
        .iter()
        .map(|h| In::<Health>::open(&node, &s(&format!("{}/{h}", names::HEALTH)), 1))
        .collect::<Result<_, _>>()
        .map_err(e)?;
    let daq = In::<DaqFrame>::open(&node, &s(names::DAQ), 1).map_err(e)?;
    let rt = shared::rt::apply(&cfg.rt.logger, "logger-proc")?;
    let mut health = HealthPub::open(&node, &cfg, "logger", role::LOGGER, rt.fifo).map_err(e)?;

    shared::proc::notify_ready("logger: subscribed to every service");
    let mut acc = vec![
        Account::new(daq.name(), 1),
        Account::new(cmd.name(), n_inst),
        Account::new(st.name(), n_inst),
        Account::new(sup.name(), 1),
        Account::new(dac.name(), 1),
    ];
    let mut h_acc: Vec<u64> = vec![0; healths.len()];
    let (mut f_daq, mut f_cmd, mut f_st, mut f_sup, mut f_dac, mut f_h) =
        (DaqFrame::zeroed(), SupplyCmd::zeroed(), CtrlState::zeroed(), SupplyState::zeroed(), SimDac::zeroed(), Health::zeroed());
    let mut stats = LoopStats::default();
    let mut drain = |acc: &mut Vec<Account>, h_acc: &mut Vec<u64>| -> Result<u64, String> {
        let mut got = 0;
        while daq.take(&mut f_daq).map_err(e)? {
            acc[0].see(0, f_daq.seq);
            got += 1;
        }
        while cmd.take(&mut f_cmd).map_err(e)? {
            acc[1].see(f_cmd.instance as usize, f_cmd.seq);
        }
        while st.take(&mut f_st).map_err(e)? {
            acc[2].see(f_st.instance as usize, f_st.seq);
        }
        while sup.take(&mut f_sup).map_err(e)? {
            acc[3].see(0, f_sup.seq);
        }
        while dac.take(&mut f_dac).map_err(e)? {
            acc[4].see(0, f_dac.seq);
        }
        for (i, h) in healths.iter().enumerate() {
            while h.take(&mut f_h).map_err(e)? {
                h_acc[i] += 1;
            }
        }
        Ok(got)
    };
    let mut watch = shared::proc::AllocWatch::default();
    // from here on, small allocations (iceoryx2's per-sample Rc) come from the locked pool
    shared::alloc::arm_pool();
    while !ipc::stop_requested() {
        daq.wait(Duration::from_millis(50));
        watch.tick(stats.ticks, &health);
        if stats.ticks < shared::proc::WARMUP_TICKS {
            health.connect();
        }
        stats.ticks += drain(&mut acc, &mut h_acc)?;
        stats.gaps = acc.iter().map(|a| a.gaps).sum();
        health.tick(ipc::now_ns(), &stats, watch.base(), 0);
    }
    shared::proc::notify_stopping("logger: stopping");
    // the last samples of the run
    std::thread::sleep(Duration::from_millis(50));
    stats.ticks += drain(&mut acc, &mut h_acc)?;
    watch.finish(&mut stats, &health);
    stats.gaps = acc.iter().map(|a| a.gaps).sum();
    for (n, c) in health_names.iter().zip(&h_acc) {
        acc.push(Account { service: s(&format!("{}/{n}", names::HEALTH)), samples: *c, gaps: 0, last: vec![] });
    }
    let summary = Summary { role: "logger", stats, services: acc.clone() };
    shared::proc::write_summary(args.common.summary.as_deref(), &summary);
    let line: Vec<String> = acc.iter().take(5).map(|a| format!("{} {} samples/{} gaps", a.service, a.samples, a.gaps)).collect();
    eprintln!("logger-proc: {}; {} heap allocations in the loop ({} pool blocks for {} publishes)", line.join(", "), stats.loop_allocs, stats.loop_pool_allocs, stats.loop_publishes);
    Ok(())
}

fn main() -> ExitCode {
    shared::proc::exit_with("logger-proc", run())
}
