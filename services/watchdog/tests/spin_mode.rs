//! The watchdog process logic in spin mode (busy polling), with real iceoryx2.
mod common;

#[test]
fn in_spin_mode_the_watchdog_latches_clears_and_sees_the_sensor_go() {
    common::watchdog_latches_clears_and_sees_the_sensor_go(
        detangle_shared::config::WaitMode::Spin,
        "s",
    );
}
