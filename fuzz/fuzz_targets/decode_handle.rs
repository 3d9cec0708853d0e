//! Bytes -> MAVLink decoder -> `link::convert` -> `Core`, on both links (the GCS link through
//! `holdfast::daemon::dispatch`, as the daemon runs it), with the invariants of
//! `tests/support/pipeline.rs` (finite thrust in [-1, 1], one COMMAND_ACK per command, bounded
//! outputs). The input is split into datagrams: the first byte of each chunk picks the link
//! (bit 0), the time advance (bits 1..7) and, with the next byte, the chunk length.

#![no_main]

use std::sync::LazyLock;

use holdfast::daemon::core::Core;
use libfuzzer_sys::fuzz_target;

#[path = "../../tests/support/pipeline.rs"]
mod pipeline;

static CONFIG: LazyLock<holdfast::config::Config> =
    LazyLock::new(|| holdfast::config::Config::load(None).expect("built-in config"));

// A fresh core per input (about 0.6 ms: the design), so every crash reproduces alone.
fuzz_target!(|data: &[u8]| {
    let core = Core::new(CONFIG.clone(), &Default::default()).expect("core");
    let mut h = pipeline::Harness::armed(core);
    let mut rest = data;
    while rest.len() >= 2 {
        let (ctl, len) = (rest[0], usize::from(rest[1]));
        rest = &rest[2..];
        let n = len.min(rest.len());
        let (chunk, tail) = rest.split_at(n);
        rest = tail;
        h.advance(u64::from(ctl >> 1));
        if ctl & 1 == 1 {
            h.vehicle_datagram(chunk);
        } else {
            h.gcs_datagram(chunk);
        }
        if ctl == 0xFE {
            h.tick();
        }
        h.finish_redesigns();
    }
    h.tick();
});
