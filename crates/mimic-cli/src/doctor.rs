//! `mimic doctor`: is everything native in place? ([`mimic::doctor`])

use std::process::ExitCode;

use clap::Args;

#[derive(Debug, Args)]
pub struct DoctorArgs {
    /// Print the checks as one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

pub fn run(args: &DoctorArgs) -> anyhow::Result<ExitCode> {
    let (checks, survey) = mimic::doctor::checks();
    let ok = checks.iter().all(|c| c.ok);
    if args.json {
        let devices: Vec<serde_json::Value> = survey
            .iter()
            .map(|(d, r)| match r {
                Ok(()) => serde_json::json!({ "device": d, "ok": true }),
                Err(why) => serde_json::json!({ "device": d, "ok": false, "why": why }),
            })
            .collect();
        println!("{}", serde_json::json!({ "ok": ok, "kernels": mimic_kernels::selected().name(), "devices": devices, "checks": checks }));
    } else {
        for c in &checks {
            let mark = if c.ok { "ok  " } else { "FAIL" };
            println!("{mark} {:<13} {}", c.name, c.detail);
            if let Some(fix) = &c.fix {
                println!("     {:<13} fix: {fix}", "");
            }
        }
        let failed = checks.iter().filter(|c| !c.ok).count();
        if ok {
            println!("all {} checks passed", checks.len());
        } else {
            println!("{failed} of {} checks failed", checks.len());
        }
    }
    Ok(if ok { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}
