//! The default controller's parts, each switched off alone, on the matrix's rigs
//! (`smactl matrix`): which part costs accuracy where. `cargo run --release -p smactl
//! --features examples --example matrix_ablation -- MEDIUM [D_MM] [tuned|product|KEY=VALUE,...]` (default still-air,
//! 0.508 mm, the paper-matched variant unless `VARIANT=physics`; the rig's tuned gains,
//! `smactl tune`'s, unless a row says otherwise). With
//! `TRACE=T0,T1` each command-line row also prints its ticks between T0 and T1 s; `ALPHA_X`,
//! `KP_K`, `GAMMA` and `ALPHA_M` change the calibration's speed, the model's grid, the
//! law's adaptation gain (the paper's law's, and the default's where no harmonic learns or
//! the periodic table carries a sine; elsewhere the tuned default adapts at
//! `harmonic_gamma`, which a `harmonic_gamma=G` row changes) and the thermal law's
//! reference rate.

use sma_settings::config::ControllerMode;
use sma_settings::Config;
use smactl::matrix;

/// One cell: the RMS error, or with DETAIL=1 also the amplitude ratio, the lag and the
/// largest current.
fn cell(res: &smactl::sim::SimResult) {
    let c = &res.channels[0];
    if std::env::var("DETAIL").is_ok() {
        print!(
            " {:>6.2}/{:.2}/{:.0}/{:.2}A",
            c.rms_error_pct_pp,
            c.amplitude_ratio.unwrap_or(f64::NAN),
            c.phase_lag_deg.unwrap_or(f64::NAN),
            c.max_current_a
        );
    } else {
        print!(" {:>9.2}", c.rms_error_pct_pp);
    }
}

/// Environment variable `name` as a number, if set and one.
fn env_f64(name: &str) -> Option<f64> {
    std::env::var(name).ok().and_then(|v| v.parse::<f64>().ok())
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let medium = sma_plant::Medium::from_name(args.first().map(String::as_str).unwrap_or("still-air")).expect("a medium");
    let d = args.get(1).map(|s| s.parse::<f64>()).transpose()?.unwrap_or(0.508) * 1e-3;
    // VARIANT=physics: the rig whose h comes from the correlations
    let variant = match std::env::var("VARIANT") {
        Ok(v) => sma_plant::Variant::from_name(&v).ok_or_else(|| anyhow::anyhow!("VARIANT={v}: paper or physics"))?,
        Err(_) => sma_plant::Variant::Paper,
    };
    let (mut cfg, setup) = matrix::set_up(medium, variant, d)?;
    // ALPHA_X=F scales the calibrated alpha and beta together (the same static gain, a
    // faster or slower observer) for every row
    if let Some(x) = env_f64("ALPHA_X") {
        cfg.controller.alpha *= x;
        cfg.controller.beta *= x;
    }
    // KP_K=K and GAMMA=G: another model grid or law's adaptation gain for every row
    if let Some(k) = std::env::var("KP_K").ok().and_then(|v| v.parse::<usize>().ok()) {
        cfg.controller.kp.k = k;
        cfg.controller.kp.w0 = 0.0254 / (k * (k + 1) / 2) as f64;
    }
    if let Some(g) = env_f64("GAMMA") {
        cfg.controller.gamma = g;
    }
    // NOISE_X=F scales the displacement sensor's noise (after the calibration and tuning)
    if let Some(x) = env_f64("NOISE_X") {
        cfg.rig.sensor.noise_v *= x;
    }
    // ALPHA_M=R: another rate of the thermal law's reference model for every row
    if let Some(a) = env_f64("ALPHA_M") {
        cfg.controller.alpha_m = a;
    }
    println!("{setup:?}");
    type Edit = fn(&mut Config);
    let parts: [(&str, Edit); 8] = [
        ("all on", |_| {}),
        ("preview off", |c| c.controller.comp.preview_s = Some(0.0)),
        ("feed-forward off", |c| c.controller.comp.feedforward = Some(false)),
        ("feedback off", |c| {
            c.controller.comp.y_kp = Some(0.0);
            c.controller.comp.y_ki = Some(0.0);
        }),
        ("supply inversion off", |c| c.controller.comp.supply_inversion = Some(false)),
        ("harmonics off", |c| c.controller.comp.harmonic_rate = Some(0.0)),
        ("headroom off", |c| c.controller.kp.headroom = Some(0.0)),
        ("fb+harm+headroom off", |c| {
            c.controller.comp.y_kp = Some(0.0);
            c.controller.comp.y_ki = Some(0.0);
            c.controller.comp.harmonic_rate = Some(0.0);
            c.controller.kp.headroom = Some(0.0);
        }),
    ];
    // REFS=sine-80,steps runs only those references
    let only: Option<Vec<String>> = std::env::var("REFS").ok().map(|v| v.split(',').map(String::from).collect());
    let refs: Vec<_> = matrix::references(setup.bandwidth_hz, setup.alpha)
        .into_iter()
        .filter(|r| only.as_ref().is_none_or(|o| o.contains(&r.0)))
        .collect();
    print!("{:<22}", "part");
    for (name, ..) in &refs {
        print!(" {name:>9}");
    }
    println!();
    print!("{:<22}", "paper's law 100 Hz");
    for (_, _, r, dur, from) in &refs {
        let res = matrix::run_cell(&cfg, ControllerMode::Paper, r, *dur, *from)?;
        print!(" {:>9.2}", res.channels[0].rms_error_pct_pp);
    }
    println!();
    // further rows from the command line, each KEY=VALUE[,KEY=VALUE...] over the tuned
    // gains, or `product` for the untuned defaults
    for spec in args.iter().skip(2) {
        let mut c = cfg.clone();
        if spec == "product" {
            c.controller.comp = Default::default();
        } else if spec != "tuned" {
            for kv in spec.split(',') {
                smactl::tune::set_key(&mut c.controller.comp, kv)?;
            }
        }
        print!("{:<22}", spec);
        for (_, _, r, dur, from) in &refs {
            let res = matrix::run_cell(&c, ControllerMode::Default, r, *dur, *from)?;
            cell(&res);
        }
        println!();
        // TRACE=T0,T1: this row's ticks between T0 and T1 s, every 5th, on the first reference
        if let Some((t0, t1)) = std::env::var("TRACE").ok().and_then(|v| {
            let (a, b) = v.split_once(',')?;
            Some((a.parse::<f64>().ok()?, b.parse::<f64>().ok()?))
        }) {
            let (_, _, r, dur, from) = &refs[0];
            let mut t = c.clone();
            t.controller.mode = ControllerMode::Default;
            t.run.rate_hz = 1000.0;
            t.reference = r.clone();
            (t.run.duration_s, t.run.score_from_s) = (*dur, *from);
            println!("   t_s     r_mm    y_mm   i_cmd  i_meas   t_hat     t_r       u   T_true");
            let mut k = 0u64;
            smactl::sim::run(&t, &mut |row: &smactl::sim::TraceRow| {
                if row.t >= t0 && row.t <= t1 {
                    if k.is_multiple_of(5) {
                        let o = &row.out;
                        println!(
                            "{:7.3} {:8.3} {:7.3} {:7.2} {:7.2} {:7.2} {:7.2} {:7.1} {:7.1}",
                            row.t,
                            o.r * 1e3,
                            o.y * 1e3,
                            o.i_cmd,
                            row.i_meas,
                            o.t_hat,
                            o.t_r,
                            o.u,
                            row.truth.t
                        );
                    }
                    k += 1;
                }
            })?;
        }
    }
    if args.len() > 2 {
        return Ok(());
    }
    for (name, edit) in parts {
        let mut c = cfg.clone();
        edit(&mut c);
        print!("{name:<22}");
        for (_, _, r, dur, from) in &refs {
            let res = matrix::run_cell(&c, ControllerMode::Default, r, *dur, *from)?;
            cell(&res);
        }
        println!();
    }
    Ok(())
}
