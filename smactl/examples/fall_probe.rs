//! What the calibration's cut-and-fall sees on one wire of the simulated rig, beside the
//! lumped alpha = 4h/(rho c d) at the hot end (docs/controller.md, Known limits).
//!
//! `cargo run --release -p smactl --features examples --example fall_probe -- MEDIUM [paper|physics] AMPS`
//! holds AMPS for 400 s, prints the state and the film coefficient there, cuts the current and
//! prints T, the martensite fraction and the displacement until the displacement is back to
//! 5 % of its stroke, with the alpha the procedure would read from that fall.

use sma_plant::{Medium, Rig, RigParams, Variant};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: fall_probe MEDIUM paper|physics AMPS";
    let medium = args.get(1).and_then(|m| Medium::from_name(m)).expect(usage);
    let variant = args.get(2).and_then(|v| Variant::from_name(v)).expect(usage);
    let amps: f64 = args.get(3).and_then(|a| a.parse().ok()).expect(usage);
    let p = RigParams { medium, variant, ..RigParams::default() };
    let mut rig = Rig::new(&p, 1).expect("rig");
    let dt = 1e-3;
    let y0 = rig.truth(0).y;
    rig.set_current(0, amps);
    for _ in 0..400_000 {
        rig.advance(dt);
    }
    let hot = rig.truth(0);
    let h = p.convection().h(p.wire.d, hot.t, p.t_inf);
    let alpha_lumped = 4.0 * h / (p.wire.d * p.wire.rho * p.wire.c);
    println!(
        "held {amps} A: T {:.2} C, xi {:.4}, stress {:.1} MPa, stroke {:.3} mm, h {h:.0} W/m2K, 4h/(rho c d) {alpha_lumped:.3} 1/s",
        hot.t,
        hot.xi,
        hot.sigma / 1e6,
        (hot.y - y0) * 1e3
    );
    let stroke = hot.y - y0;
    let (mut t, mut next_print) = (0.0, 0.0);
    rig.set_current(0, 0.0);
    while t < 600.0 {
        rig.advance(dt);
        t += dt;
        let s = rig.truth(0);
        if t >= next_print {
            println!("  t {t:.3} s: T {:.2} C, xi {:.3}, stroke {:.3} mm", s.t, s.xi, (s.y - y0) * 1e3);
            next_print += 0.25 / alpha_lumped;
        }
        if s.y - y0 <= 0.05 * stroke {
            println!("  at 5 % of the stroke after {t:.4} s: the procedure reads alpha = 3.0 / t = {:.3} 1/s", 3.0 / t);
            return;
        }
    }
    println!("  did not fall to 5 % of the stroke within 600 s");
}
