//! The words every crate of the rig shares, each defined once: the address
//! of a sensor node, the signal path a coil is read through and how a node
//! chooses it (Section V of Hehn et al. 2019), what a capture was taken for,
//! the room's keys in rig.toml and the scenario files, and where in a TOML
//! file a problem is.
//!
//! A leaf: it depends on no crate of ours, so that the drivers (which know
//! nothing of dipoles) and the science (which knows nothing of serial ports)
//! can speak of the same node, path and key with one type each.

mod words;

pub mod toml_location;

pub use toml_location::{TomlError, TomlLocation, line_col};
pub use words::{CaptureKind, CoilModelKey, PathMode, SensorAddress, Side, SignalPath, TxModelKey};

#[cfg(feature = "toml")]
pub use toml_location::TomlDocument;

/// An error and its causes in one line, `outer: inner: innermost`: how the
/// rig prints every error. By the crates' convention a variant that has a
/// source does not repeat it in its own message, so each cause shows once.
pub fn error_chain(error: &(dyn std::error::Error + 'static)) -> String {
    let mut text = error.to_string();
    let mut cause = error.source();
    while let Some(c) = cause {
        text.push_str(": ");
        text.push_str(&c.to_string());
        cause = c.source();
    }
    text
}

#[cfg(test)]
mod tests {
    #[derive(Debug)]
    struct Layer(&'static str, Option<Box<Layer>>);

    impl std::fmt::Display for Layer {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str(self.0)
        }
    }

    impl std::error::Error for Layer {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            self.1.as_deref().map(|l| l as _)
        }
    }

    #[test]
    fn every_cause_once_outer_first() {
        let e = Layer(
            "point k=3",
            Some(Box::new(Layer(
                "node 5",
                Some(Box::new(Layer("timeout", None))),
            ))),
        );
        assert_eq!(super::error_chain(&e), "point k=3: node 5: timeout");
    }
}
