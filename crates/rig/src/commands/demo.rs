//! `rig demo`: the paper's experiment in the virtual lab, with its table.

use crate::experiment;
use crate::report::{self, table};
use anyhow::Result;
use std::path::PathBuf;

#[derive(Debug)]
pub struct DemoRequest {
    pub scenario: Option<PathBuf>,
    pub out: PathBuf,
    pub seed: Option<u64>,
    pub offline: bool,
    /// The result as Markdown (docs/results.md), without the report page
    /// and the timing.
    pub markdown: bool,
}

impl DemoRequest {
    /// The command line that prints this demo's Markdown, as it names itself.
    fn markdown_command(&self) -> String {
        let scenario = self
            .scenario
            .as_ref()
            .map(|p| format!(" --scenario {}", p.display()));
        let seed = self.seed.map(|s| format!(" --seed {s}"));
        let offline = if self.offline { " --offline" } else { "" };
        let [scenario, seed] = [scenario, seed].map(Option::unwrap_or_default);
        format!("rig demo --markdown{offline}{scenario}{seed}")
    }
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
    let title = format!(
        "The paper's experiment in the virtual lab ({}): scenario {}, noise seed {seed}",
        if a.offline {
            "offline"
        } else {
            "captured through the instruments on pseudo-terminals"
        },
        scenario.name()
    );
    if a.markdown {
        let (command, rows) = (a.markdown_command(), &result.rows);
        print!(
            "{}",
            report::markdown(&command, &title, rows, &result.notes)
        );
        return Ok(());
    }
    print!("{}", table(&title, &result.rows));
    println!();
    println!("{}", report::AGAINST_TRUTH);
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
