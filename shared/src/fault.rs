//! The faults supply-proc latches, as a typed set. On the wire the set travels as its bits
//! (`SupplyState::fault`, `Health::fault`, `SupplyControl::fault`); everywhere else it is a
//! [`FaultSet`], so a raw bit cannot be mistaken for a count or a channel.

use core::fmt;

/// One latched fault. Each forces every output to 0 A until a reset clears it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum Fault {
    /// No complete command within the watchdog window, or DAQ frames arriving without their
    /// commands (a dead or hung controller).
    Watchdog = 1,
    /// A controller stopped (its process is gone). Never cleared by a reset.
    PeerLost = 2,
    /// A channel's temperature went above its limit (the controller's estimate above
    /// `safety.t_hat_max_c`).
    OverTemp = 4,
    /// A channel's measured displacement left `[safety.y_min_m, safety.y_max_m]`.
    Stroke = 8,
    /// supply-proc's own model of a wire, driven by the current it writes, went above
    /// `safety.t_wire_max_c` (the independent thermal guard).
    WireHot = 16,
}

impl Fault {
    /// Every fault, in bit order.
    pub const ALL: [Fault; 5] = [Fault::Watchdog, Fault::PeerLost, Fault::OverTemp, Fault::Stroke, Fault::WireHot];

    /// Its bit.
    pub const fn bit(self) -> u32 {
        self as u32
    }

    /// The name logs and reports use.
    pub const fn name(self) -> &'static str {
        match self {
            Fault::Watchdog => "watchdog",
            Fault::PeerLost => "peer lost",
            Fault::OverTemp => "over-temperature",
            Fault::Stroke => "stroke limit",
            Fault::WireHot => "wire hot (thermal model)",
        }
    }
}

/// A set of [`Fault`]s. Empty means outputs follow the commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
#[repr(transparent)]
pub struct FaultSet(u32);

impl FaultSet {
    /// No fault.
    pub const EMPTY: FaultSet = FaultSet(0);

    /// The set of the bits known here (unknown bits from a newer peer are dropped).
    pub const fn from_bits(bits: u32) -> FaultSet {
        let mut known = 0;
        let mut i = 0;
        while i < Fault::ALL.len() {
            known |= Fault::ALL[i].bit();
            i += 1;
        }
        FaultSet(bits & known)
    }

    /// The set as wire bits.
    pub const fn bits(self) -> u32 {
        self.0
    }

    /// A set of one fault.
    pub const fn of(f: Fault) -> FaultSet {
        FaultSet(f.bit())
    }

    /// Whether no fault is in the set.
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// Whether `f` is in the set.
    pub const fn contains(self, f: Fault) -> bool {
        self.0 & f.bit() != 0
    }

    /// Add `f`; true when it was not in the set before.
    pub fn insert(&mut self, f: Fault) -> bool {
        let new = !self.contains(f);
        self.0 |= f.bit();
        new
    }

    /// Faults in either set.
    pub const fn union(self, o: FaultSet) -> FaultSet {
        FaultSet(self.0 | o.0)
    }

    /// Faults in `self` and not in `o`.
    pub const fn minus(self, o: FaultSet) -> FaultSet {
        FaultSet(self.0 & !o.0)
    }

    /// Faults in both sets.
    pub const fn and(self, o: FaultSet) -> FaultSet {
        FaultSet(self.0 & o.0)
    }

    /// The faults in the set, in bit order.
    pub fn iter(self) -> impl Iterator<Item = Fault> {
        Fault::ALL.into_iter().filter(move |f| self.contains(*f))
    }
}

impl From<Fault> for FaultSet {
    fn from(f: Fault) -> FaultSet {
        FaultSet::of(f)
    }
}

/// The names, comma-separated (`none` for the empty set); writes without allocating, so
/// the loop's log lines can use it.
impl fmt::Display for FaultSet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_empty() {
            return f.write_str("none");
        }
        let mut first = true;
        for x in self.iter() {
            if !first {
                f.write_str(", ")?;
            }
            f.write_str(x.name())?;
            first = false;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_set_round_trips_through_its_wire_bits_and_drops_unknown_ones() {
        let mut s = FaultSet::EMPTY;
        assert!(s.insert(Fault::Watchdog));
        assert!(!s.insert(Fault::Watchdog), "already in");
        s.insert(Fault::Stroke);
        assert_eq!(FaultSet::from_bits(s.bits()), s);
        assert_eq!(FaultSet::from_bits(s.bits() | 1 << 30), s);
        assert_eq!(s.to_string(), "watchdog, stroke limit");
        assert_eq!(FaultSet::EMPTY.to_string(), "none");
        assert_eq!(s.minus(Fault::Watchdog.into()), FaultSet::of(Fault::Stroke));
    }

    #[test]
    fn every_fault_has_its_own_bit() {
        let mut all = 0;
        for f in Fault::ALL {
            assert_eq!(f.bit().count_ones(), 1, "{f:?}");
            assert_eq!(all & f.bit(), 0, "{f:?} shares a bit");
            all |= f.bit();
        }
    }
}
