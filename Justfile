# Recipes for the lab and for development. `just --list` shows them.

# The paper's experiment end to end in the virtual lab, with its table.
demo *ARGS:
    cargo run --release -p rig -- demo {{ARGS}}

# Simulate a scenario offline into a folder (rig.toml, captures, truth).
simulate SCENARIO="crates/fixtures/scenarios/office.toml" OUT="out/sim":
    cargo run --release -p rig -- simulate --scenario {{SCENARIO}} --out {{OUT}} --force

# Calibrate every sensor from a calibration capture (replacing the file: it comes from the capture).
calibrate DIR="out/sim":
    cargo run --release -p rig -- calibrate --config {{DIR}}/rig.toml --capture {{DIR}}/calibration.jsonl --out {{DIR}}/calibration.toml --force

# Calibrate from the field alone, references ignored (--anchors uses them).
self-calibrate DIR="out/sim" *ARGS:
    cargo run --release -p rig -- calibrate --config {{DIR}}/rig.toml --capture {{DIR}}/calibration.jsonl --out {{DIR}}/calibration.self.toml --force --method self {{ARGS}}

# Locate the TX along a trajectory capture with the calibration.
localize DIR="out/sim":
    cargo run --release -p rig -- localize --config {{DIR}}/rig.toml --capture {{DIR}}/trajectory.jsonl --calibration {{DIR}}/calibration.toml --out {{DIR}}/poses.csv --force

# The whole test suite as CI runs it, the virtual lab on pseudo-terminals too.
test:
    cargo test --workspace

# In the lab: capture the calibration points (--resume continues a capture).
capture-calibration CONFIG="out/lab/rig.toml" OUT="out/lab/calibration.jsonl" *ARGS:
    cargo run --release -p rig -- capture-calibration --config {{CONFIG}} --out {{OUT}} {{ARGS}}

# In the lab: capture the trajectory, prisms labelled by the calibration's field.
capture-trajectory CONFIG="out/lab/rig.toml" OUT="out/lab/trajectory.jsonl" CAL="out/lab/calibration.toml" *ARGS:
    cargo run --release -p rig -- capture-trajectory --config {{CONFIG}} --out {{OUT}} --calibration {{CAL}} {{ARGS}}

# Serve a scenario's instruments on pseudo-terminals, as fast as they go (SPEED=1: real time, a capture takes over half an hour); Ctrl-C stops.
sim SCENARIO="crates/fixtures/scenarios/office.toml" OUT="out/lab" SPEED="0":
    cargo run --release -p rig -- sim serve --scenario {{SCENARIO}} --out {{OUT}} --speed {{SPEED}}

# Re-record the replayed session of the hil-tests (after a deliberate change of the rig's traffic).
record:
    bash -c 'set -e; rm -rf out/rec-lab crates/fixtures/recordings/office-calibration-4; cargo build --release -p rig; (sleep 60 | target/release/rig sim serve --scenario crates/fixtures/scenarios/office.toml --out out/rec-lab --speed 0 --stop-at-eof &); sleep 2; D=crates/fixtures/recordings/office-calibration-4; mkdir -p $D; target/release/rig capture-calibration --config out/rec-lab/rig.toml --out $D/calibration.jsonl --points 4 --record $D; cp out/rec-lab/rig.toml $D/'

# Capture throughput through the pseudo-terminals, points per second.
bench-capture:
    cargo bench -p hil-tests --bench capture_throughput

# Benchmarks: pose fit, calibration.
bench:
    cargo bench --workspace

# Formatting and lints, as required before a commit.
check:
    cargo fmt --all -- --check
    cargo clippy --workspace --all-targets -- -D warnings

# Plan N sensors for a scenario from the bound (see docs/planning.md).
plan-sensors SCENARIO="crates/fixtures/scenarios/office.toml" OUT="out/plan" COUNT="8" *ARGS:
    cargo run --release -p rig -- plan sensors --scenario {{SCENARIO}} --count {{COUNT}} --out {{OUT}} {{ARGS}}

# Plan K calibration poses for a scenario's trajectory from the bound (see docs/planning.md).
plan-calibration SCENARIO="crates/fixtures/scenarios/office.toml" OUT="out/plancal" POINTS="40" *ARGS:
    cargo run --release -p rig -- plan calibration --scenario {{SCENARIO}} --points {{POINTS}} --out {{OUT}} {{ARGS}}

# Write docs/results.md from the demo's Markdown (rig/tests/results_doc.rs holds the file equal to it).
results:
    bash -c 'set -e; cargo build --release -p rig; { target/release/rig demo --markdown --out out/results; echo; target/release/rig demo --markdown --offline --scenario crates/fixtures/scenarios/office-real.toml --out out/results-real; } > docs/results.md'

# One HTML page with the paper's figures of a demo's or a capture's folder.
report DIR="out/demo":
    cargo run --release -p rig -- report --dir {{DIR}}
