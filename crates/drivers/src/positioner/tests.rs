use super::*;
use crate::line::LineIo;
use crate::scpi::{Identity, ScpiError};
use crate::transport::{MemoryTransport, Transport};
use proptest::prelude::*;
use std::thread;
use std::time::Duration;

#[test]
fn commands_and_replies_round_trip() {
    for c in [
        Command::Identify,
        Command::PlanCount(Plan::Calibration),
        Command::PlanCount(Plan::Trajectory),
        Command::Move(Plan::Trajectory, 99),
        Command::PositionIndex,
    ] {
        assert_eq!(Command::parse(&c.to_line()), Ok(Some(c.clone())));
    }
    let cases = [
        (Command::PlanCount(Plan::Calibration), Reply::Count(40)),
        (Command::Move(Plan::Calibration, 3), Reply::Ok),
        (
            Command::Move(Plan::Calibration, 300),
            Reply::Error(ScpiError::out_of_range()),
        ),
        (Command::PositionIndex, Reply::Index(None)),
        (
            Command::PositionIndex,
            Reply::Index(Some((Plan::Trajectory, 7))),
        ),
    ];
    for (c, r) in cases {
        assert_eq!(Reply::parse(&c, &r.to_line()), Ok(r));
    }
}

#[test]
fn bad_lines_give_scpi_errors() {
    assert_eq!(Command::parse("  ").unwrap(), None);
    assert_eq!(Command::parse("JUMP").unwrap_err().code, -113);
    assert_eq!(Command::parse("MOVE").unwrap_err().code, -109);
    assert_eq!(Command::parse("MOVE CAL").unwrap_err().code, -109);
    assert_eq!(Command::parse("MOVE UP,1").unwrap_err().code, -224);
    assert_eq!(Command::parse("MOVE CAL,-1").unwrap_err().code, -104);
    assert_eq!(
        Command::parse("MOVE CAL,99999999999").unwrap_err().code,
        -222
    );
    assert_eq!(Command::parse("*IDN? x").unwrap_err().code, -108);
    assert_eq!(
        Command::parse("move traj,2").unwrap(),
        Some(Command::Move(Plan::Trajectory, 2))
    );
    assert!(Reply::parse(&Command::Move(Plan::Calibration, 1), "DONE").is_err());
    assert!(Reply::parse(&Command::PositionIndex, "CAL,x").is_err());
    assert!(Reply::parse(&Command::PlanCount(Plan::Calibration), "-1").is_err());
}

/// These reach the user inside "bad reply to ..." and must read as they did.
#[test]
fn decode_errors_name_what_came() {
    let msg = |c: Command, line: &str| Reply::parse(&c, line).unwrap_err().to_string();
    assert_eq!(
        msg(Command::PlanCount(Plan::Calibration), "-1"),
        r#""-1" is not a pose index or count"#
    );
    assert_eq!(
        msg(Command::Move(Plan::Calibration, 1), " DONE"),
        r#""DONE" is neither OK nor ERR"#
    );
    assert_eq!(
        msg(Command::PositionIndex, "CAL"),
        r#""CAL" is not <plan>,<index>"#
    );
    assert_eq!(msg(Command::PositionIndex, "UP,1"), r#"unknown plan "UP""#);
    assert_eq!(
        msg(Command::PositionIndex, "CAL, x"),
        r#""x" is not a pose index or count"#
    );
    assert_eq!(
        msg(Command::PositionIndex, "ERR 1,x"),
        r#"error text "x" is not quoted"#
    );
    assert_eq!(
        msg(Command::Identify, "a"),
        r#"*IDN? reply has 1 fields, expected 4: "a""#
    );
    assert_eq!(
        DecodeError::Unexpected("OK".into()).to_string(),
        r#"unexpected reply "OK""#
    );
}

proptest! {
    #[test]
    fn parsers_never_panic(s in "\\PC{0,40}") {
        let _ = Command::parse(&s);
        for c in [Command::Identify, Command::PositionIndex,
                  Command::PlanCount(Plan::Trajectory), Command::Move(Plan::Calibration, 0)] {
            let _ = Reply::parse(&c, &s);
        }
    }

    /// Whatever bytes the stage sends, every call of the driver returns (an
    /// error or a value) instead of panicking.
    #[test]
    fn the_driver_never_panics_on_any_reply_bytes(
        bytes in proptest::collection::vec(any::<u8>(), 0..120),
    ) {
        let (host, mut dev) = MemoryTransport::pair("positioner", "stage");
        let config = PositionerConfig { timeout: Duration::ZERO, move_timeout: Duration::ZERO };
        let mut p = Positioner::new(host, config);
        let mut reply = bytes.clone();
        reply.extend_from_slice(b"\n");
        for call in 0..4 {
            dev.write_all(&reply).unwrap();
            let _ = match call {
                0 => p.identify().map(drop),
                1 => p.plan_count(Plan::Trajectory).map(drop),
                2 => p.move_to(Plan::Calibration, 1),
                _ => p.position_index().map(drop),
            };
        }
    }
}

#[test]
fn driver_against_a_scripted_stage() {
    let (host, dev) = MemoryTransport::pair("positioner", "stage");
    let h = thread::spawn(move || {
        let mut io = LineIo::new(dev);
        let mut at = Some((Plan::Calibration, 0u32));
        loop {
            let line = match io.read_line(Duration::from_millis(20)) {
                Ok(l) => l,
                Err(e) if e.is_timeout() => continue,
                Err(_) => return,
            };
            let reply = match Command::parse(&line) {
                Ok(None) => continue,
                Err(e) => Reply::Error(e),
                Ok(Some(Command::Identify)) => Reply::Identity(Identity {
                    manufacturer: "Lab".into(),
                    model: "Stage".into(),
                    serial: "1".into(),
                    firmware: "0.1".into(),
                }),
                Ok(Some(Command::PlanCount(Plan::Calibration))) => Reply::Count(40),
                Ok(Some(Command::PlanCount(Plan::Trajectory))) => Reply::Count(100),
                Ok(Some(Command::Move(p, i))) => {
                    let n = if p == Plan::Calibration { 40 } else { 100 };
                    if i < n {
                        at = Some((p, i));
                        Reply::Ok
                    } else {
                        Reply::Error(ScpiError::out_of_range())
                    }
                }
                Ok(Some(Command::PositionIndex)) => Reply::Index(at),
            };
            if io.write_line(&reply.to_line(), "\r\n").is_err() {
                return;
            }
        }
    });
    let mut p = Positioner::new(host, PositionerConfig::default());
    assert_eq!(p.identify().unwrap().model, "Stage");
    assert_eq!(p.plan_count(Plan::Calibration).unwrap(), 40);
    assert_eq!(p.plan_count(Plan::Trajectory).unwrap(), 100);
    assert_eq!(p.position_index().unwrap(), Some((Plan::Calibration, 0)));
    p.move_to(Plan::Trajectory, 5).unwrap();
    assert_eq!(p.position_index().unwrap(), Some((Plan::Trajectory, 5)));
    let err = p.move_to(Plan::Calibration, 40).unwrap_err();
    assert!(
        matches!(&err, PositionerError::Device { error, .. } if error.code == -222),
        "{err}"
    );
    drop(p);
    h.join().unwrap();
}
