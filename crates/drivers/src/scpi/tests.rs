use super::wire::{parse_bool_reply, parse_complete_reply, parse_register_reply};
use super::*;
use crate::line::LineIo;
use crate::transport::{MemoryTransport, Transport};
use proptest::prelude::*;
use std::thread;
use std::time::Duration;

#[test]
fn parses_long_short_and_case_forms() {
    let cases = [
        ("*IDN?", Command::Identify),
        ("*idn?", Command::Identify),
        ("*RST", Command::Reset),
        ("OUTP ON", Command::SetOutput(true)),
        ("output:state off", Command::SetOutput(false)),
        (":SOUR:OUTP 1", Command::SetOutput(true)),
        ("OUTP?", Command::QueryOutput),
        ("FREQ 125000", Command::SetFrequency(125000.0)),
        ("frequency 125 kHz", Command::SetFrequency(125000.0)),
        ("FREQ 1.25E5", Command::SetFrequency(125000.0)),
        ("FREQ?", Command::QueryFrequency),
        ("MEAS:CURR?", Command::MeasureCurrent),
        ("measure:current:ac?", Command::MeasureCurrent),
        ("MEAS:VOLT?", Command::MeasureVoltage),
        ("SYST:ERR?", Command::NextError),
        ("system:error:next?", Command::NextError),
        ("STAT:QUES?", Command::QuestionableStatus),
        ("STATus:QUEStionable:EVENt?", Command::QuestionableStatus),
    ];
    for (line, want) in cases {
        assert_eq!(Command::parse(line), Ok(want), "{line}");
    }
}

#[test]
fn parse_errors_are_the_scpi_codes() {
    let code = |l: &str| Command::parse(l).unwrap_err().code;
    assert_eq!(code("FOO?"), -113);
    assert_eq!(code("OUTPU ON"), -113); // neither short nor long form
    assert_eq!(code("OUTP"), -109);
    assert_eq!(code("OUTP MAYBE"), -224);
    assert_eq!(code("FREQ abc"), -104);
    assert_eq!(code("FREQ inf"), -104);
    assert_eq!(code("FREQ NaN"), -104);
    assert_eq!(code("FREQ 5 GHZ"), -131);
    assert_eq!(code("OUTP? 1"), -108);
    assert_eq!(code("*IDN"), -113);
}

#[test]
fn programs_split_on_semicolons() {
    let p = parse_program("OUTP ON;FREQ?;BAD");
    assert_eq!(p.len(), 3);
    assert_eq!(p[0], Ok(Command::SetOutput(true)));
    assert_eq!(p[1], Ok(Command::QueryFrequency));
    assert_eq!(p[2].as_ref().unwrap_err().code, -113);
    assert!(parse_program("  \r").is_empty());
}

#[test]
fn commands_round_trip_through_their_line() {
    for c in [
        Command::Identify,
        Command::Reset,
        Command::ClearStatus,
        Command::OperationComplete,
        Command::SetOutput(true),
        Command::SetOutput(false),
        Command::QueryOutput,
        Command::SetFrequency(124_999.5),
        Command::QueryFrequency,
        Command::MeasureCurrent,
        Command::MeasureVoltage,
        Command::NextError,
        Command::QuestionableStatus,
    ] {
        assert_eq!(Command::parse(&c.to_line()), Ok(c.clone()));
    }
}

#[test]
fn error_queue_is_fifo_and_overflows_per_scpi() {
    let mut q = ErrorQueue::new(3);
    assert_eq!(q.pop(), ScpiError::none());
    q.push(ScpiError::undefined_header());
    q.push(ScpiError::out_of_range());
    q.push(ScpiError::over_current());
    q.push(ScpiError::undefined_header());
    assert_eq!(q.pop().code, -113);
    assert_eq!(q.pop().code, -222);
    assert_eq!(q.pop().code, -350);
    assert_eq!(q.pop().to_reply(), "0,\"No error\"");
}

#[test]
fn replies_parse_strictly() {
    assert_eq!(
        ScpiError::parse_reply("-113,\"Undefined header\"").unwrap(),
        ScpiError::undefined_header()
    );
    assert!(ScpiError::parse_reply("-113,Undefined header").is_err());
    assert!(ScpiError::parse_reply("x,\"a\"").is_err());
    assert!(
        ScpiError::parse_reply(&ScpiError::over_current().to_reply())
            .unwrap()
            .is_over_current()
    );
    assert!(Identity::parse_reply("a,b,c").is_err());
    assert!(Identity::parse_reply("a,b,c,d,e").is_err());
    assert_eq!(parse_number_reply("1.25E5").unwrap(), 125000.0);
    assert!(parse_number_reply("9.91E37").is_err());
    assert!(parse_number_reply("nan").is_err());
    assert!(parse_number_reply("inf").is_err());
    assert!(parse_bool_reply("2").is_err());
}

/// These reach the user inside "bad reply to ..." and must read as they did.
#[test]
fn decode_errors_name_what_came() {
    let msg = |e: DecodeError| e.to_string();
    let cases = [
        (
            ScpiError::parse_reply(" x ").map(drop),
            r#"" x " is not <code>,"<text>""#,
        ),
        (
            ScpiError::parse_reply(" x ,\"a\"").map(drop),
            r#"error code "x " is not an integer"#,
        ),
        (
            ScpiError::parse_reply("1, a ").map(drop),
            r#"error text "a" is not quoted"#,
        ),
        (
            Identity::parse_reply(" a,b ").map(drop),
            r#"*IDN? reply has 2 fields, expected 4: " a,b ""#,
        ),
        (parse_bool_reply(" 2").map(drop), r#"" 2" is not 1 or 0"#),
        (
            parse_number_reply(" x").map(drop),
            r#"" x" is not a number"#,
        ),
        (
            parse_number_reply("9.91E37 ").map(drop),
            r#""9.91E37 " is the SCPI not-a-number value"#,
        ),
        (
            parse_register_reply("-1").map(drop),
            r#""-1" is not a 16-bit register value"#,
        ),
        (
            parse_complete_reply(" 0").map(drop),
            r#"*OPC? answered " 0", expected 1"#,
        ),
    ];
    for (got, want) in cases {
        assert_eq!(got.map_err(msg), Err(want.to_owned()));
    }
}

proptest! {
    #[test]
    fn parsers_never_panic(s in "\\PC{0,60}") {
        let _ = parse_program(&s);
        let _ = ScpiError::parse_reply(&s);
        let _ = Identity::parse_reply(&s);
        let _ = parse_number_reply(&s);
        let _ = parse_register_reply(&s);
        let _ = parse_bool_reply(&s);
        let _ = parse_complete_reply(&s);
    }

    /// Whatever bytes the board sends, every query of the driver returns
    /// (an error or a value) instead of panicking.
    #[test]
    fn the_driver_never_panics_on_any_reply_bytes(
        bytes in proptest::collection::vec(any::<u8>(), 0..120),
    ) {
        let (host, mut dev) = MemoryTransport::pair("tx", "board");
        let config = TxBoardConfig { timeout: Duration::ZERO };
        let mut tx = TxBoard::new(host, config);
        let mut reply = bytes.clone();
        reply.extend_from_slice(b"\n");
        for call in 0..7 {
            dev.write_all(&reply).unwrap();
            let _ = match call {
                0 => tx.identify().map(drop),
                1 => tx.frequency().map(drop),
                2 => tx.output().map(drop),
                3 => tx.questionable_status().map(drop),
                4 => tx.next_error().map(drop),
                5 => tx.clear_status(),
                _ => tx.set_output(true),
            };
        }
    }

    #[test]
    fn numbers_round_trip(x in -1e9f64..1e9) {
        prop_assert_eq!(parse_number_reply(&format_number(x)).unwrap(), x);
    }
}

/// A minimal TX board on the other end of a memory pipe.
fn board(end: MemoryTransport) -> thread::JoinHandle<()> {
    thread::spawn(move || {
        let mut io = LineIo::new(end);
        let mut errors = ErrorQueue::default();
        let (mut on, mut freq, mut ques) = (false, 125_000.0, 0u16);
        loop {
            let line = match io.read_line(Duration::from_millis(20)) {
                Ok(l) => l,
                Err(e) if e.is_timeout() => continue,
                Err(_) => return,
            };
            let mut replies = Vec::new();
            for cmd in parse_program(&line) {
                match cmd {
                    Err(e) => errors.push(e),
                    Ok(Command::Identify) => {
                        replies.push("Lab,TX-1,0042,1.0".to_owned());
                    }
                    Ok(Command::Reset) => (on, freq) = (false, 125_000.0),
                    Ok(Command::ClearStatus) => {
                        errors.clear();
                        ques = 0;
                    }
                    Ok(Command::OperationComplete) => replies.push("1".into()),
                    Ok(Command::SetOutput(b)) => {
                        on = b;
                        if b && freq > 200_000.0 {
                            // Simulated fault: too fast for the coil.
                            on = false;
                            ques |= QUES_OVER_CURRENT;
                            errors.push(ScpiError::over_current());
                        }
                    }
                    Ok(Command::QueryOutput) => replies.push(format_bool(on).into()),
                    Ok(Command::SetFrequency(f)) if (1e3..=1e6).contains(&f) => freq = f,
                    Ok(Command::SetFrequency(_)) => errors.push(ScpiError::out_of_range()),
                    Ok(Command::QueryFrequency) => replies.push(format_number(freq)),
                    Ok(Command::MeasureCurrent) => {
                        replies.push(format_number(if on { 1.5 } else { 0.0 }));
                    }
                    Ok(Command::MeasureVoltage) => replies.push(format_number(24.0)),
                    Ok(Command::NextError) => replies.push(errors.pop().to_reply()),
                    Ok(Command::QuestionableStatus) => {
                        replies.push(ques.to_string());
                        ques = 0;
                    }
                }
            }
            if !replies.is_empty() && io.write_line(&replies.join(";"), "\r\n").is_err() {
                return;
            }
        }
    })
}

#[test]
fn a_late_reply_for_an_earlier_host_does_not_answer_identify() {
    let (host, mut dev) = MemoryTransport::pair("tx", "board");
    // A current reading asked for by a host that was killed before it
    // came, then the board itself.
    dev.write_all(b"4.222954925216283E-1\r\n").unwrap();
    let h = board(dev);
    let mut tx = TxBoard::new(host, TxBoardConfig::default());
    assert_eq!(tx.identify().unwrap().model, "TX-1");
    // Nothing stale is left for the next query.
    assert_eq!(tx.voltage_v().unwrap(), 24.0);
    drop(tx);
    h.join().unwrap();
}

#[test]
fn tx_board_driver_against_a_scripted_board() {
    let (host, dev) = MemoryTransport::pair("tx", "board");
    let h = board(dev);
    let mut tx = TxBoard::new(host, TxBoardConfig::default());
    let id = tx.identify().unwrap();
    assert_eq!(id.model, "TX-1");
    tx.reset().unwrap();
    tx.set_frequency(125_000.0).unwrap();
    assert_eq!(tx.frequency().unwrap(), 125_000.0);
    tx.set_output(true).unwrap();
    assert!(tx.output().unwrap());
    assert_eq!(tx.current_a().unwrap(), 1.5);
    assert_eq!(tx.voltage_v().unwrap(), 24.0);
    assert!(!tx.over_current().unwrap());

    let err = tx.set_frequency(5e6).unwrap_err();
    assert!(
        matches!(&err, TxBoardError::Device { error, .. } if error.code == -222),
        "{err}"
    );
    assert!(tx.set_frequency(f64::NAN).is_err());

    tx.set_frequency(300_000.0).unwrap();
    let err = tx.set_output(true).unwrap_err();
    assert!(
        matches!(&err, TxBoardError::Device { error, .. } if error.is_over_current()),
        "{err}"
    );
    assert!(!tx.output().unwrap());
    assert!(tx.over_current().unwrap());
    assert!(!tx.over_current().unwrap());

    // Undefined headers queue errors; the driver drains them in order.
    tx.io.write_line("BOGUS;ALSO:BOGUS", "\n").unwrap();
    let errs = tx.drain_errors().unwrap();
    assert_eq!(errs.len(), 2);
    assert!(errs.iter().all(|e| e.code == -113));
    tx.clear_status().unwrap();
    drop(tx);
    h.join().unwrap();
}
