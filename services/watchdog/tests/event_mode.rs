//! The watchdog process logic in event mode (WaitSet), with real iceoryx2.
mod common;

#[test]
fn in_event_mode_the_watchdog_latches_clears_and_sees_the_sensor_go() {
    common::watchdog_latches_clears_and_sees_the_sensor_go(
        detangle_shared::config::WaitMode::Event,
        "e",
    );
}
