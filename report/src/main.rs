//! `validation-report`: reads the validation sweeps' results through SQL from the service's
//! database and writes docs/validation.md with its SVG figures, each beside the paper's
//! numbers with error bars from realisations and a verdict. The depth study's section
//! (docs/validation/depth.md, written by `cargo run --release -p dem --example depth_study`)
//! is included as it stands.
//!
//!   cargo run --release -p report -- --db data/validation.sqlite --out docs/validation.md

mod budget;
mod data;
mod figures;
mod plot;
mod stats;
mod verdicts;

use std::fmt::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;

/// Writes docs/validation.md (and its SVG figures) from the validation sweeps' runs.
#[derive(Parser)]
#[command(name = "validation-report", version, about)]
struct Cli {
    /// The service's SQLite database holding the sweeps of examples/validation/.
    #[arg(long, default_value = "data/validation.sqlite")]
    db: PathBuf,
    /// The report to write; its figures go to the folder `validation/` beside it.
    #[arg(long, default_value = "docs/validation.md")]
    out: PathBuf,
    /// The depth study's section to include (written by the dem example `depth_study`).
    #[arg(long, default_value = "docs/validation/depth.md")]
    depth: PathBuf,
    /// The depth study's raw runs, whose paired variants give each alpha row its error
    /// budget (fit window, intercept, domain, preparation, plate rule).
    #[arg(long, default_value = "docs/validation/depth-runs.json")]
    depth_runs: PathBuf,
    /// The mechanism's section to include (written by the dem example `mechanism`).
    #[arg(long, default_value = "docs/validation/mechanism.md")]
    mechanism: PathBuf,
    /// The paired study against LAMMPS (written by `bench/lammps-paired`), whose conclusion
    /// the report quotes and links.
    #[arg(long, default_value = "docs/lammps-paired.md")]
    lammps_paired: PathBuf,
    /// Wait until every validation sweep has ended (checking every 30 s) before writing.
    #[arg(long)]
    wait: bool,
    /// Also write the report's alpha per sweep and fit group as JSON to this file (the one
    /// group fit of `dem::group_fit`, as the service's `fits` give it for the same runs).
    #[arg(long)]
    fits_json: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            return match cli::args_answer("validation-report", &e) {
                cli::ArgsAnswer::Print(text) => {
                    print!("{text}");
                    ExitCode::SUCCESS
                }
                cli::ArgsAnswer::Fail(line) => {
                    eprintln!("{line}");
                    ExitCode::from(2)
                }
            };
        }
    };
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("validation-report: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: &Cli) -> Result<()> {
    if cli.wait {
        loop {
            if cli.db.exists() {
                let (sweeps, active) = data::pending(&data::open(&cli.db)?)?;
                if sweeps > 0 && active == 0 {
                    break;
                }
                eprintln!("{active} of {sweeps} validation sweeps still running");
            }
            std::thread::sleep(std::time::Duration::from_secs(30));
        }
    }
    budget::load(&cli.depth_runs)?;
    let db = data::open(&cli.db)?;
    let runs = data::runs(&db)?;
    if runs.is_empty() {
        eprintln!(
            "note: {} holds no finished run of a sweep named 'validation: ...' yet (submit examples/validation/*.json)",
            cli.db.display()
        );
    }
    if let Some(path) = &cli.fits_json {
        let text = serde_json::to_string_pretty(&stats::fits_by_group(&runs))?;
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    let cost = data::cost(&db)?;
    let dir = cli
        .out
        .parent()
        .map(|p| p.join("validation"))
        .unwrap_or_else(|| PathBuf::from("validation"));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let sections = [
        figures::f0_against_v(&runs, &dir)?,
        figures::fig3_candidates(&runs),
        figures::early_stop(&runs),
        figures::n_gamma_against_depth(&runs, &dir)?,
        figures::alpha_against_tau(&runs, &dir)?,
        figures::alpha_against_restitution(&runs, &dir)?,
        figures::collapse(&runs, &dir)?,
        figures::f_post(&runs, &dir)?,
        figures::drag_traces(&db, &runs, &dir)?,
        figures::snapshots(&db, &runs, &dir)?,
    ];
    let mechanism = figures::mechanism(&cli.mechanism.with_file_name("mechanism-runs.json"), &dir)?;
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Validation: the paper's figures, reproduced through the service\n\n\
         Generated by `cargo run --release -p report -- --db {} --out {}` from the runs of the\n\
         sweeps in `examples/validation/` (submitted through the service like any user's: REST,\n\
         workers, SQLite; see README, \"Validation\"); do not edit by hand. Figures are in\n\
         `docs/validation/`. Units are the paper's (m, d, g; time in t_g). Error bars are from\n\
         realisations (packing seeds): standard errors of means unless a figure says standard\n\
         deviation (the paper's error bars).\n",
        cli.db.display(),
        cli.out.display()
    );
    let _ = writeln!(
        md,
        "Verdicts: a figure agrees within the paper's scatter when our value and the paper's differ\n\
         by less than twice σ = sqrt(se_ours^2 + sd_ours^2 / 5), our standard error plus that of\n\
         the paper's 5 realisations if they scatter like ours (the paper gives no error of its own\n\
         figures); otherwise it differs, by the stated amount and number of σ.\n"
    );
    let _ = writeln!(
        md,
        "Campaign: {} sweeps, {} uplift tests and {} packings; the tests took {:.0} core-seconds\n\
         ({:.2e} grain-steps), the packings {:.0} s, measured on this shared 2-core machine (each\n\
         job on one worker slot); {:.0} s of wall time from the first submission to the last result.\n",
        cost.sweeps,
        cost.tests,
        cost.packings,
        cost.test_core_s,
        cost.grain_steps,
        cost.packing_s,
        cost.wall_s
    );
    let _ = writeln!(
        md,
        "## Summary\n\n| figure | paper | ours ± error | verdict |\n|---|---|---|---|"
    );
    for s in sections.iter().chain(std::iter::once(&mechanism)) {
        for r in &s.rows {
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} |",
                r.figure, r.paper, r.ours, r.verdict
            );
        }
    }
    md.push('\n');
    for s in &sections {
        md.push_str(&s.markdown);
    }
    include_section(
        &mut md,
        "What sets alpha at depth, and the modelling choices",
        "depth study's",
        &cli.depth,
    );
    include_section(
        &mut md,
        "The mechanism: how much of the column moves at the peak",
        "mechanism's",
        &cli.mechanism,
    );
    md.push_str(&mechanism.markdown);
    // The second opinion: the paired study's own conclusion, quoted as it wrote it.
    let _ = writeln!(md, "## A second opinion: LAMMPS on the same packings\n");
    match std::fs::read_to_string(&cli.lammps_paired) {
        Ok(text) => {
            let conclusion = text
                .split("## Conclusion\n")
                .nth(1)
                .and_then(|rest| rest.split("\n\n").find(|p| !p.trim().is_empty()))
                .unwrap_or("(no conclusion in it)");
            let _ = writeln!(
                md,
                "From [lammps-paired.md](lammps-paired.md), where every figure and verdict is: {}\n",
                conclusion.trim()
            );
        }
        Err(e) => {
            let _ = writeln!(
                md,
                "(The paired study {} is missing: {e}.)\n",
                cli.lammps_paired.display()
            );
        }
    }
    std::fs::write(&cli.out, md).with_context(|| format!("writing {}", cli.out.display()))?;
    eprintln!(
        "wrote {} and its figures in {}",
        cli.out.display(),
        dir.display()
    );
    Ok(())
}

/// Appends the generated section at `path` under the heading `title`, or a line saying
/// that `whose` section is missing.
fn include_section(md: &mut String, title: &str, whose: &str, path: &std::path::Path) {
    match std::fs::read_to_string(path) {
        Ok(text) => {
            let _ = writeln!(md, "## {title}\n");
            md.push_str(&text);
        }
        Err(e) => {
            let _ = writeln!(
                md,
                "(The {whose} section {} is missing: {e}.)\n",
                path.display()
            );
        }
    }
}
