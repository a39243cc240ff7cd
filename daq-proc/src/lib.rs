//! daq-proc's sampling, independent of the transport its frames travel on: the ADC source
//! (the simulated rig, a comedi board, or the shared fake board with the simulated rig wired
//! behind it) and how one tick's samples fill a [`DaqFrame`].

use sma_plant::{Rig, Sample};

use crate::split::{HelperStuck, RigSplit};
use sma_wire::{DaqFrame, SimDac, SimTruth};

pub mod split;
pub mod stage;

/// Where the samples come from.
// one per stage, built once: the fake board's inputs beside the rig cost nothing there
#[allow(clippy::large_enum_variant)]
pub enum Source {
    /// The simulated rig, driven by supply-proc's DAC values (`split` before `rig`: a helper
    /// thread stepping its wires stops before the rig goes).
    Sim { split: Option<RigSplit>, rig: Rig, samples: Vec<Sample> },
    /// A comedi board (the supply is driven by supply-proc directly).
    Hw(BoardInputs),
    /// The shared fake board: supply-proc writes its outputs, which program the simulated
    /// rig's supply here; the rig's sensor drives its inputs, which are read back through
    /// the board's ranges and codes like a real board's.
    Fake { split: Option<RigSplit>, rig: Rig, samples: Vec<Sample>, inputs: BoardInputs },
}

/// A board and the buffers one read of its inputs fills.
pub struct BoardInputs {
    board: sma_hw::Board,
    y: Vec<f64>,
    i: Vec<f64>,
    yc: Vec<u32>,
    ic: Vec<u32>,
}

impl BoardInputs {
    fn open(cfg: &sma_settings::Config, n: usize) -> Result<BoardInputs, SourceError> {
        let board =
            sma_hw::Board::open(&cfg.hw, sma_hw::opener(&cfg.hw)).map_err(|why| SourceError::Board { source: cfg.source.clone(), why })?;
        Ok(BoardInputs { board, y: vec![0.0; n], i: vec![0.0; n], yc: vec![0; n], ic: vec![0; n] })
    }
    /// Read every wire's inputs into the frame.
    fn read(&mut self, frame: &mut DaqFrame, k: u64, t_s: f64) -> Result<(), SourceError> {
        let BoardInputs { board, y, i, yc, ic } = self;
        board.read_all(y, i, yc, ic).map_err(|why| SourceError::Board { source: String::new(), why })?;
        frame.seq = k;
        frame.t_s = t_s;
        for ch in 0..y.len() {
            frame.y_m[ch] = y[ch];
            frame.i_meas_a[ch] = i[ch];
            frame.y_code[ch] = yc[ch].min(u16::MAX as u32) as u16;
            frame.i_code[ch] = ic[ch].min(u16::MAX as u32) as u16;
        }
        Ok(())
    }
}

/// A sampling source that could not be opened or read, naming the config it came from.
#[derive(Debug)]
pub enum SourceError {
    /// The simulated rig's parameters.
    Rig {
        /// The config file.
        source: String,
        /// The bad key.
        why: sma_plant::RigError,
    },
    /// The DAQ board.
    Board {
        /// The config file (empty for a read in the loop).
        source: String,
        /// The board's error.
        why: sma_hw::HwError,
    },
}

impl std::fmt::Display for SourceError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SourceError::Rig { source, why } => write!(f, "{source}: {why}"),
            SourceError::Board { source, why } if source.is_empty() => write!(f, "{why}"),
            SourceError::Board { source, why } => write!(f, "{source}: {why}"),
        }
    }
}

impl std::error::Error for SourceError {}

impl Source {
    /// The source `cfg.hw.backend` names, for `n` channels.
    pub fn open(cfg: &sma_settings::Config, n: usize) -> Result<Source, SourceError> {
        match cfg.hw.backend {
            sma_hw::Backend::Sim => {
                let rig = Rig::new(&cfg.rig, n).map_err(|why| SourceError::Rig { source: cfg.source.clone(), why })?;
                Ok(Source::Sim { split: None, rig, samples: vec![Sample::default(); n] })
            }
            sma_hw::Backend::Comedi => Ok(Source::Hw(BoardInputs::open(cfg, n)?)),
            sma_hw::Backend::Fake => {
                let rig = Rig::new(&cfg.rig, n).map_err(|why| SourceError::Rig { source: cfg.source.clone(), why })?;
                Ok(Source::Fake { split: None, rig, samples: vec![Sample::default(); n], inputs: BoardInputs::open(cfg, n)? })
            }
        }
    }
    /// supply-proc answered: the simulated rig takes the programming voltages of its
    /// message, the fake board's rig what the board's outputs hold now (the codes
    /// supply-proc wrote, not the message's record of them).
    pub fn set_dac(&mut self, d: &SimDac, n: usize) {
        match self {
            Source::Sim { rig, .. } => {
                for ch in 0..n {
                    rig.set_program_volts(ch, d.v_prog[ch]);
                }
            }
            Source::Fake { rig, inputs, .. } => {
                for ch in 0..n {
                    rig.set_program_volts(ch, inputs.board.output_volts(ch).unwrap_or(0.0));
                }
            }
            Source::Hw(_) => {}
        }
    }
    /// Let the simulated rig's time pass (the real rig's passes by itself), half its wires on
    /// the helper thread when one was started.
    pub fn advance(&mut self, dt: f64) -> Result<(), HelperStuck> {
        match self {
            Source::Sim { split: Some(s), rig, .. } | Source::Fake { split: Some(s), rig, .. } => s.advance(rig, dt),
            Source::Sim { rig, .. } | Source::Fake { rig, .. } => {
                rig.advance(dt);
                Ok(())
            }
            Source::Hw(_) => Ok(()),
        }
    }
    /// Wires the helper thread steps (0: none).
    pub fn helper_wires(&self) -> usize {
        match self {
            Source::Sim { split: Some(s), rig, .. } | Source::Fake { split: Some(s), rig, .. } => s.wires(rig.n_channels()),
            _ => 0,
        }
    }
    /// Step the simulated rig's upper half of wires on a helper thread pinned to `cpus`
    /// (nothing to split for hardware). Start it after the real-time setup: it inherits it.
    pub fn start_split(&mut self, cpus: Vec<usize>) -> std::io::Result<()> {
        if let Source::Sim { split, rig, .. } | Source::Fake { split, rig, .. } = self {
            *split = Some(RigSplit::start(rig.n_channels(), cpus)?);
        }
        Ok(())
    }
    /// Whether the source has a hidden truth to publish (a simulated rig).
    pub fn has_truth(&self) -> bool {
        !matches!(self, Source::Hw(_))
    }
    /// The simulated rig's hidden state, as of the last sample (nothing for hardware).
    pub fn truth(&self, out: &mut SimTruth) {
        if let Source::Sim { rig, .. } | Source::Fake { rig, .. } = self {
            fill_truth(out, rig);
        }
    }
    /// Sample every channel into the frame.
    pub fn sample(&mut self, frame: &mut DaqFrame, k: u64, t_s: f64) -> Result<(), SourceError> {
        match self {
            Source::Sim { rig, samples, .. } => {
                rig.sample(samples);
                fill_frame(frame, samples, k, t_s);
            }
            Source::Fake { rig, samples, inputs, .. } => {
                // the rig's sensor drives the board's inputs, which are then read as on a board
                rig.sample(samples);
                for (ch, s) in samples.iter().enumerate() {
                    (inputs.y[ch], inputs.i[ch]) = (s.y, s.i);
                }
                let BoardInputs { board, y, i, .. } = inputs;
                board.drive_inputs(y, i).map_err(|why| SourceError::Board { source: String::new(), why })?;
                inputs.read(frame, k, t_s)?;
            }
            Source::Hw(inputs) => inputs.read(frame, k, t_s)?,
        }
        Ok(())
    }
}

/// Copy the simulated rig's hidden state of every channel into `out` (daq-proc's
/// `/sim/truth`, and `smactl sim`'s recording of it).
pub fn fill_truth(out: &mut SimTruth, rig: &Rig) {
    for ch in 0..rig.n_channels() {
        let t = rig.truth(ch);
        out.t_wire_c[ch] = t.t;
        out.xi[ch] = t.xi;
        out.i_wire_a[ch] = t.i;
        out.y_true_m[ch] = t.y;
    }
}

/// Copy one tick's samples into a DAQ frame.
pub fn fill_frame(frame: &mut DaqFrame, samples: &[Sample], k: u64, t_s: f64) {
    frame.seq = k;
    frame.t_s = t_s;
    for (ch, s) in samples.iter().enumerate() {
        frame.y_m[ch] = s.y;
        frame.i_meas_a[ch] = s.i;
        frame.y_code[ch] = s.y_code;
        frame.i_code[ch] = s.i_code;
    }
}
