use super::*;

#[test]
fn a_stepped_wall_clock_is_told_once_and_the_track_clock_does_not_follow_it() {
    let clock = Clock {
        start: Instant::now(),
        unix_start_s: 1_000.0,
    };
    let now = clock.start + Duration::from_secs(10);
    let mut offset = 0.0;
    // The wall clock as the monotonic one has it, and within the drift allowed.
    assert_eq!(clock.wall_step(&mut offset, 1_010.0, now), None);
    assert_eq!(clock.wall_step(&mut offset, 1_010.3, now), None);
    // An hour back: told once, with its size.
    let step = clock.wall_step(&mut offset, 1_010.0 - 3_600.0, now);
    assert!(step.is_some_and(|s| (s + 3_600.0).abs() < 1e-9), "{step:?}");
    assert_eq!(
        clock.wall_step(&mut offset, 1_011.0 - 3_600.0, now + Duration::from_secs(1)),
        None
    );
    // The track's own seconds go on from the start.
    assert!((clock.s(now) - 10.0).abs() < 1e-9);
}
