//! The report's cases: each fault of docs/reliability.md alone at a modest
//! rate, port drops within and beyond the grace time, a silent node, and
//! all at once, with the rig.toml change a case makes and the faults left
//! when the one that stopped the capture is cleared.

use fixtures::faults::{Device, Faults, PlanFilter, PortDrop, RebootNode, SilentNode, TxFault};
use fixtures::scenario::Scenario;
use lab::config::RigConfig;
use serde::Serialize;

/// rig.toml settings a case changes from what `rig sim serve` writes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct CaptureTweak {
    /// `[capture] port_grace_s`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub port_grace_s: Option<f64>,
    /// `[capture] reply_timeout_ms` (a shorter one makes a lossy radio
    /// cheaper in wall time: the reduced report of the test suite).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reply_timeout_ms: Option<u64>,
    /// `[capture] radio_budget_ms` (with a shorter reply timeout, a silent
    /// node is given up on sooner).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub radio_budget_ms: Option<u64>,
}

impl CaptureTweak {
    pub(super) fn apply(&self, config: &mut RigConfig) {
        let c = config.capture.get_or_insert_with(Default::default);
        if let Some(g) = self.port_grace_s {
            c.port_grace_s = g;
        }
        if let Some(t) = self.reply_timeout_ms {
            c.reply_timeout_ms = t;
        }
        if let Some(b) = self.radio_budget_ms {
            c.radio_budget_ms = b;
        }
    }

    /// `self` with what `over` sets.
    pub(super) fn and(self, over: CaptureTweak) -> CaptureTweak {
        CaptureTweak {
            port_grace_s: over.port_grace_s.or(self.port_grace_s),
            reply_timeout_ms: over.reply_timeout_ms.or(self.reply_timeout_ms),
            radio_budget_ms: over.radio_budget_ms.or(self.radio_budget_ms),
        }
    }
}

/// One row to run: a fault (or all), how it is set, the rig.toml change.
#[derive(Debug, Clone, PartialEq)]
pub struct Case {
    pub fault: String,
    pub setting: String,
    pub faults: Faults,
    pub tweak: CaptureTweak,
    /// The faults of the lab `--resume` runs against if the capture stops:
    /// these faults without the one the rig cannot recover from.
    pub cleared: Faults,
}

/// A point of `n` at `fraction` of the way, never the first or past the
/// last (so there are points before it to check and it is captured).
fn at(n: u32, fraction: f64) -> u32 {
    ((f64::from(n) * fraction) as u32).clamp(1, n - 1)
}

/// The cases of the report for `n` points of `scenario`: each fault of
/// docs/reliability.md alone at a modest rate, a port drop of each device within the
/// grace time and one beyond it, a silent node, and all at once.
pub fn cases(scenario: &Scenario, n: u32) -> Vec<Case> {
    let addresses: Vec<u8> = scenario.sensors.iter().map(|s| s.address.0).collect();
    let pick = |i: usize| addresses.get(i.min(addresses.len().saturating_sub(1)));
    let (Some(&reboot_address), Some(&silent_address)) =
        (pick(addresses.len() / 2), pick(addresses.len()))
    else {
        return Vec::new();
    };
    let mid = at(n, 0.4);
    let alone = |fault: &str, setting: String, faults: Faults| Case {
        fault: fault.into(),
        setting,
        cleared: faults.clone(),
        faults,
        tweak: CaptureTweak::default(),
    };
    let mut out = vec![
        alone(
            "frame_loss",
            "0.05 per frame and receiver".into(),
            Faults {
                frame_loss: 0.05,
                ..Faults::none()
            },
        ),
        alone(
            "byte_corruption",
            "0.005 per byte".into(),
            Faults {
                byte_corruption: 0.005,
                ..Faults::none()
            },
        ),
        alone(
            "duplicate_replies",
            "0.1 per reply".into(),
            Faults {
                duplicate_replies: 0.1,
                ..Faults::none()
            },
        ),
        alone(
            "reply_delay_ms",
            "20 ms every node reply".into(),
            Faults {
                reply_delay_ms: 20,
                ..Faults::none()
            },
        ),
        alone(
            "reboot_node",
            format!("node {reboot_address} at k={mid}"),
            Faults {
                reboot_node: Some(RebootNode {
                    address: reboot_address,
                    at_point: mid,
                    plan: PlanFilter::Any,
                }),
                ..Faults::none()
            },
        ),
        alone(
            "no_target",
            "0.1 per fine-adjust".into(),
            Faults {
                no_target: 0.1,
                ..Faults::none()
            },
        ),
        alone(
            "tx_fault",
            format!("over-current at k={mid}"),
            Faults {
                tx_fault: Some(TxFault {
                    at_point: mid,
                    plan: PlanFilter::Any,
                }),
                ..Faults::none()
            },
        ),
    ];
    for device in Device::ALL {
        out.push(alone(
            "port_drop",
            format!("{device} gone 1 s at k={mid} (grace 10 s)"),
            Faults {
                port_drop: Some(PortDrop {
                    device,
                    at_point: mid,
                    seconds: 1.0,
                    plan: PlanFilter::Any,
                }),
                ..Faults::none()
            },
        ));
    }
    out.push(Case {
        fault: "port_drop".into(),
        setting: format!("tx gone 3 s at k={mid}, port_grace_s = 1"),
        faults: Faults {
            port_drop: Some(PortDrop {
                device: Device::Tx,
                at_point: mid,
                seconds: 3.0,
                plan: PlanFilter::Any,
            }),
            ..Faults::none()
        },
        tweak: CaptureTweak {
            port_grace_s: Some(1.0),
            ..CaptureTweak::default()
        },
        cleared: Faults::none(),
    });
    out.push(Case {
        fault: "silent_node".into(),
        setting: format!("node {silent_address} silent at k={mid}..{}", mid + 1),
        faults: Faults {
            silent_node: Some(SilentNode {
                address: silent_address,
                from_point: mid,
                points: 2,
                plan: PlanFilter::Any,
            }),
            ..Faults::none()
        },
        tweak: CaptureTweak::default(),
        cleared: Faults::none(),
    });
    let (reboot_at, tx_at, drop_at, silent_at) = (at(n, 0.2), at(n, 0.4), at(n, 0.6), at(n, 0.8));
    let all = Faults {
        frame_loss: 0.05,
        byte_corruption: 0.005,
        duplicate_replies: 0.05,
        reply_delay_ms: 5,
        no_target: 0.05,
        reboot_node: Some(RebootNode {
            address: reboot_address,
            at_point: reboot_at,
            plan: PlanFilter::Any,
        }),
        tx_fault: Some(TxFault {
            at_point: tx_at,
            plan: PlanFilter::Any,
        }),
        port_drop: Some(PortDrop {
            device: Device::Tachymeter,
            at_point: drop_at,
            seconds: 1.0,
            plan: PlanFilter::Any,
        }),
        silent_node: Some(SilentNode {
            address: silent_address,
            from_point: silent_at,
            points: 1,
            plan: PlanFilter::Any,
        }),
        ..Faults::none()
    };
    out.push(Case {
        fault: "all at once".into(),
        setting: format!(
            "loss 0.05, corruption 0.005, duplicates 0.05, delay 5 ms, no_target 0.05, \
             reboot k={reboot_at}, tx_fault k={tx_at}, tachymeter gone 1 s k={drop_at}, \
             node {silent_address} silent k={silent_at}"
        ),
        cleared: Faults {
            silent_node: None,
            ..all.clone()
        },
        faults: all,
        tweak: CaptureTweak::default(),
    });
    out
}

/// The harsher rows, as a radio in a real building gives: frame loss 0.1
/// and 0.2 per frame and receiver, each with byte corruption 0.01, a node
/// reboot and no_target 0.1. The rig must complete these captures with no
/// operator action.
pub fn harsh_cases(scenario: &Scenario, n: u32) -> Vec<Case> {
    let addresses: Vec<u8> = scenario.sensors.iter().map(|s| s.address.0).collect();
    let Some(&reboot_address) = addresses.get(addresses.len() / 2) else {
        return Vec::new();
    };
    let reboot_at = at(n, 0.4);
    [0.1, 0.2]
        .into_iter()
        .map(|frame_loss| {
            let faults = Faults::harsh_radio(frame_loss, reboot_address, reboot_at);
            Case {
                fault: "harsh radio".into(),
                setting: format!(
                    "loss {frame_loss}, corruption 0.01, no_target 0.1, reboot node {reboot_address} k={reboot_at}"
                ),
                cleared: faults.clone(),
                faults,
                tweak: CaptureTweak::default(),
            }
        })
        .collect()
}
