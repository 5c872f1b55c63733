use super::*;
use crate::line::LineIo;
use crate::transport::MemoryTransport;
use proptest::prelude::*;
use std::thread;
use std::time::Duration;

#[test]
fn request_lines_parse_with_and_without_trid_and_trailing_zero() {
    let raw = parse_request_line("%R1Q,9027,3:1.5,1.25,0,0,0")
        .unwrap()
        .unwrap();
    assert_eq!((raw.rpc, raw.trid), (9027, 3));
    let a = Request::from_raw(&raw).unwrap();
    let raw4 = parse_request_line("%R1Q,9027:1.5,1.25,0,0")
        .unwrap()
        .unwrap();
    assert_eq!(raw4.trid, 0);
    assert_eq!(Request::from_raw(&raw4).unwrap(), a);
    assert!(parse_request_line("").unwrap().is_none());
    assert!(parse_request_line("\r").unwrap().is_none());
    let raw = parse_request_line("%R1Q,5004,1:").unwrap().unwrap();
    assert_eq!(Request::from_raw(&raw).unwrap(), Request::GetInstrumentName);
    let raw = parse_request_line("%R1Q,9029,2:0.1,0.1").unwrap().unwrap();
    assert!(matches!(
        Request::from_raw(&raw),
        Ok(Request::Search { .. })
    ));
    let raw = parse_request_line("%R1Q,9037,2:0.1,0.1,1")
        .unwrap()
        .unwrap();
    assert!(matches!(
        Request::from_raw(&raw),
        Err(RequestError::BadParameters { .. })
    ));
    let raw = parse_request_line("%R1Q,1234,5:").unwrap().unwrap();
    assert_eq!(
        Request::from_raw(&raw),
        Err(RequestError::Unavailable(1234))
    );
    assert_eq!(format_unavailable(5), "%R1P,3081,5:3081");
    assert!(parse_request_line("%R1Q,abc:").is_err());
    assert!(parse_request_line("R1Q,0:").is_err());
}

#[test]
fn every_request_round_trips() {
    let all = [
        Request::NullProc,
        Request::GetDoublePrecision,
        Request::GetComSwVersion,
        Request::GetInstrumentNo,
        Request::GetInstrumentName,
        Request::GetSwVersion,
        Request::SetStation {
            e0: 1.25,
            n0: -3.5,
            h0: 0.1,
            hi: 0.0,
        },
        Request::DoMeasure {
            program: tmc::DEF_DIST,
            inclination: tmc::AUTO_INC,
        },
        Request::GetSimpleMea {
            wait_ms: 500,
            inclination: 1,
        },
        Request::GetCoordinate {
            wait_ms: 500,
            inclination: 1,
        },
        Request::MakePositioning {
            hz: 0.1234567890123,
            v: std::f64::consts::FRAC_PI_2,
            pos_mode: 0,
            atr_mode: 1,
        },
        Request::FineAdjust {
            search_hz: 0.01,
            search_v: 0.01,
        },
        Request::Search {
            hz_area: 0.2,
            v_area: 0.1,
        },
        Request::MeasDistanceAngle { mode: 1 },
    ];
    for r in all {
        let line = r.to_line(4);
        let raw = parse_request_line(&line).unwrap().unwrap();
        assert_eq!(raw.trid, 4);
        assert_eq!(Request::from_raw(&raw).unwrap(), r, "{line}");
    }
}

#[test]
fn replies_parse_strictly() {
    let r = parse_reply_line("%R1P,0,3:0,1.5,1.25,10.75").unwrap();
    assert_eq!(
        (r.rc_com, r.trid, r.rc),
        (ReturnCode::Ok, 3, Some(ReturnCode::Ok))
    );
    assert_eq!(r.values.len(), 3);
    let r = parse_reply_line("%R1P,0,1:0,\"TS30 \\\"x\\\"\"").unwrap();
    assert_eq!(r.values[0].as_str("name").unwrap(), "TS30 \"x\"");
    let r = parse_reply_line("%R1P,0,0:0,1996,'07','2f'").unwrap();
    assert_eq!(r.values[1], Token::Byte(7));
    assert_eq!(r.values[2], Token::Byte(0x2f));
    let r = parse_reply_line("%R1P,3081,2:").unwrap();
    assert_eq!(r.rc_com, ReturnCode::ComProcUnavailable);
    assert_eq!(r.rc, None);
    assert_eq!(
        parse_reply_line("%R1P,0,2:8710").unwrap().rc,
        Some(ReturnCode::AutNoTarget)
    );
    for bad in [
        "%R1P,0,2:",
        "%R1Q,0,2:0",
        "%R1P,0,2",
        "%R1P,x,2:0",
        "%R1P,0,2:0,\"open",
        "%R1P,0,2:0,'1'",
        "%R1P,0,2:0,,1",
        "%R1P,0,2:0,1 2",
        "%R1P,0,2:\"0\"",
        "%R1P,0,99999:0",
    ] {
        assert!(parse_reply_line(bad).is_err(), "{bad}");
    }
    assert!(Token::Bare("nan".into()).as_f64("x").is_err());
    assert!(Token::Bare("inf".into()).as_f64("x").is_err());
    assert_eq!(Token::Bare("0x1A".into()).as_i64("x").unwrap(), 26);
}

#[test]
fn values_format_as_geocom_expects() {
    assert_eq!(Value::Double(1e-7).to_string(), "0.0000001");
    assert_eq!(Value::Double(2.0).to_string(), "2");
    assert_eq!(Value::Str("a\"b%".into()).to_string(), "\"a\\\"b\\%\"");
    assert_eq!(Value::Byte(0x1a).to_string(), "'1A'");
    assert_eq!(ReturnCode::from_code(8710), ReturnCode::AutNoTarget);
    assert_eq!(ReturnCode::from_code(4242), ReturnCode::Other(4242));
    assert_eq!(ReturnCode::Other(4242).code(), 4242);
    assert_eq!(ReturnCode::ComProcUnavailable.code(), 3081);
}

proptest! {
    #[test]
    fn parsers_never_panic(s in "\\PC{0,80}") {
        let _ = parse_reply_line(&s);
        if let Ok(Some(raw)) = parse_request_line(&s) {
            let _ = Request::from_raw(&raw);
        }
    }

    #[test]
    fn protocol_shaped_garbage_never_panics(
        body in "[0-9,.:'\"\\\\xA-F%R1PQ-]{0,40}") {
        let _ = parse_reply_line(&format!("%R1P,0,1:{body}"));
        if let Ok(Some(raw)) = parse_request_line(&format!("%R1Q,9027,1:{body}")) {
            let _ = Request::from_raw(&raw);
        }
    }

    #[test]
    fn doubles_and_strings_round_trip(x in -1e6f64..1e6, s in "\\PC{0,20}") {
        let line = format_reply(ReturnCode::Ok, 1, ReturnCode::Ok,
                                &[Value::Double(x), Value::Str(s.clone())]);
        let r = parse_reply_line(&line).unwrap();
        prop_assert_eq!(r.values[0].as_f64("x").unwrap(), x);
        prop_assert_eq!(r.values[1].as_str("s").unwrap(), s.as_str());
    }
}

/// A scripted total station; `mangle` may rewrite each reply line.
fn station(
    end: MemoryTransport,
    mangle: impl Fn(&RawRequest, String) -> String + Send + 'static,
) -> thread::JoinHandle<Vec<String>> {
    thread::spawn(move || {
        let mut io = LineIo::new(end);
        let mut seen = Vec::new();
        loop {
            let line = match io.read_line(Duration::from_millis(20)) {
                Ok(l) => l,
                Err(e) if e.is_timeout() => continue,
                Err(_) => return seen,
            };
            seen.push(line.clone());
            let raw = match parse_request_line(&line) {
                Ok(None) => continue,
                Ok(Some(raw)) => raw,
                Err(_) => {
                    let _ = io.write_line(
                        &format_reply(
                            ReturnCode::ComCantDecodeRequest,
                            0,
                            ReturnCode::ComCantDecodeRequest,
                            &[],
                        ),
                        "\r\n",
                    );
                    continue;
                }
            };
            let ok = |values: Vec<Value>| {
                format_reply(ReturnCode::Ok, raw.trid, ReturnCode::Ok, &values)
            };
            let reply = match Request::from_raw(&raw) {
                Err(RequestError::Unavailable(_)) => format_unavailable(raw.trid),
                Err(RequestError::BadParameters { .. }) => {
                    format_reply(ReturnCode::Ok, raw.trid, ReturnCode::InvalidParameter, &[])
                }
                Ok(Request::GetInstrumentName) => ok(vec![Value::Str("TS30".into())]),
                Ok(Request::GetInstrumentNo) => ok(vec![Value::Int(123456)]),
                Ok(Request::GetSwVersion | Request::GetComSwVersion) => ok(SwVersion {
                    release: 1,
                    version: 2,
                    subversion: 3,
                }
                .to_values()),
                Ok(Request::GetDoublePrecision) => ok(vec![Value::Int(10)]),
                Ok(Request::FineAdjust { .. }) => {
                    format_reply(ReturnCode::Ok, raw.trid, ReturnCode::AutNoTarget, &[])
                }
                Ok(Request::GetSimpleMea { .. }) => ok(SimpleMeasurement {
                    hz_rad: 0.5,
                    v_rad: 1.5,
                    slope_distance_m: 4.25,
                }
                .to_values()),
                Ok(Request::GetCoordinate { .. }) => ok(Coordinate {
                    e_m: 1.0,
                    n_m: 2.0,
                    h_m: 0.5,
                    t_ms: 10,
                    e_cont_m: 1.0,
                    n_cont_m: 2.0,
                    h_cont_m: 0.5,
                    t_cont_ms: 10,
                }
                .to_values()),
                Ok(Request::MeasDistanceAngle { mode }) => ok(DistanceAngle {
                    hz_rad: 0.5,
                    v_rad: 1.5,
                    slope_distance_m: 4.25,
                    mode,
                }
                .to_values()),
                Ok(_) => ok(vec![]),
            };
            let reply = mangle(&raw, reply);
            if io.write_line(&reply, "\r\n").is_err() {
                return seen;
            }
        }
    })
}

#[test]
fn geocom_driver_against_a_scripted_station() {
    let (host, dev) = MemoryTransport::pair("tachymeter", "station");
    let h = station(dev, |_, r| r);
    let mut g = GeoCom::new(host, GeoComConfig::default());
    g.null_proc().unwrap();
    assert_eq!(g.instrument_name().unwrap(), "TS30");
    assert_eq!(g.instrument_no().unwrap(), 123456);
    assert_eq!(g.sw_version().unwrap().subversion, 3);
    assert_eq!(g.com_sw_version().unwrap().release, 1);
    assert_eq!(g.double_precision().unwrap(), 10);
    g.set_station(1.0, 2.0, 0.0, 0.0).unwrap();
    g.make_positioning(0.5, 1.5).unwrap();
    let err = g.fine_adjust(0.01, 0.01).unwrap_err();
    assert_eq!(err.return_code(), Some(ReturnCode::AutNoTarget), "{err}");
    g.search(0.2, 0.1).unwrap();
    g.do_measure(tmc::DEF_DIST, tmc::AUTO_INC).unwrap();
    let m = g.get_simple_mea(500, tmc::AUTO_INC).unwrap();
    assert_eq!(m.slope_distance_m, 4.25);
    let c = g.get_coordinate(500, tmc::AUTO_INC).unwrap();
    assert_eq!((c.e_m, c.n_m, c.h_m), (1.0, 2.0, 0.5));
    let d = g.meas_distance_angle(1).unwrap();
    assert_eq!(d.mode, 1);
    assert!(g.make_positioning(f64::NAN, 1.0).is_err());
    drop(g);
    let seen = h.join().unwrap();
    // The first request went out after an LF, which is never answered.
    assert_eq!(seen[0], "");
    assert_eq!(seen[1], "%R1Q,0,1:");
    assert_eq!(seen[2], "%R1Q,5004,2:");
    assert_eq!(seen[8], "%R1Q,9027,1:0.5,1.5,0,0,0");
}

#[test]
fn wrong_value_count_and_trid_are_errors() {
    let (host, dev) = MemoryTransport::pair("tachymeter", "station");
    let h = station(dev, |raw, r| match raw.rpc {
        rpc::TMC_GET_SIMPLE_MEA => format!("{r},0"),
        rpc::CSV_GET_INSTRUMENT_NAME => r.replace(":0,\"TS30\"", ":0,TS30"),
        rpc::TMC_GET_COORDINATE => r.replacen(&format!(",{}:", raw.trid), ",0:", 1),
        rpc::BAP_MEAS_DISTANCE_ANGLE => format_reply(
            ReturnCode::Ok,
            raw.trid,
            ReturnCode::Ok,
            &[
                Value::Double(7.0),
                Value::Double(1.0),
                Value::Double(1.0),
                Value::Int(1),
            ],
        ),
        _ => r,
    });
    let mut g = GeoCom::new(host, GeoComConfig::default());
    let err = g.get_simple_mea(0, 1).unwrap_err();
    assert!(matches!(err, GeoComError::BadReply { .. }), "{err}");
    assert!(err.to_string().contains("4 value(s)"), "{err}");
    let err = g.instrument_name().unwrap_err();
    assert!(matches!(err, GeoComError::BadReply { .. }), "{err}");
    let err = g.get_coordinate(0, 1).unwrap_err();
    assert!(
        matches!(err, GeoComError::TrIdMismatch { got: 0, .. }),
        "{err}"
    );
    // Hz of 7 rad is not an angle.
    let err = g.meas_distance_angle(1).unwrap_err();
    assert!(err.to_string().contains("0..2π"), "{err}");
    // And the link still works afterwards.
    g.null_proc().unwrap();
    drop(g);
    h.join().unwrap();
}
