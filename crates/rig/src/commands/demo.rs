//! `rig demo`: the paper's experiment in the virtual lab, with its table.

use crate::experiment;
use crate::report::table;
use anyhow::Result;
use std::path::PathBuf;

#[derive(Debug)]
pub struct DemoRequest {
    pub scenario: Option<PathBuf>,
    pub out: PathBuf,
    pub seed: Option<u64>,
    pub offline: bool,
}

pub(super) fn run(a: &DemoRequest) -> Result<()> {
    let scenario = match &a.scenario {
        Some(p) => fixtures::scenario::Scenario::load(p)?,
        None => fixtures::scenario::Scenario::office()?,
    };
    let started = std::time::Instant::now();
    let result = if a.offline {
        experiment::run_demo(&scenario, &a.out, a.seed)?
    } else {
        experiment::run_demo_instruments(&scenario, &a.out, a.seed)?
    };
    let seed = a.seed.unwrap_or(scenario.seed());
    print!(
        "{}",
        table(
            &format!(
                "The paper's experiment in the virtual lab ({}): scenario {}, noise seed {seed}",
                if a.offline {
                    "offline"
                } else {
                    "captured through the instruments on pseudo-terminals"
                },
                scenario.name()
            ),
            &result.rows
        )
    );
    println!();
    println!(
        "Errors against the virtual lab's truth; the paper's figures are its measurements in a real office."
    );
    for note in &result.notes {
        println!("{note}");
    }
    println!(
        "files in {}: rig.toml, calibration.jsonl, trajectory.jsonl, *.truth.json, calibration.toml, poses.*.csv",
        a.out.display()
    );
    let page = crate::report::page::write_report(&a.out)?;
    println!("report: {}", page.display());
    println!("took {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}
