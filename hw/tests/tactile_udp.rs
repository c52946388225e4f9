//! The tactile UDP link over a real loopback socket: round trip, freshness, malformed packets, the
//! pads' calibration applied to every frame, and the intake's faults pinned: a second sender on the same port, a replayed and a reordered
//! packet, a wrong key. In each the refused sample never reaches the driver's side
//! (`latest`), and the time from the refused packet to the counter saying so is measured.

use std::time::{Duration, Instant};
use torl_hw::tactile_udp::{
    IntakeConfig, IntakeCounters, Notice, PacketKey, SyntheticGripConfig, TAXEL_COUNT,
    TactileMonitor, TactilePacket, TactileSender, TactileSource, TactileUdpConfig,
    UdpTactileSource, encode_packet,
};

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// Waits until the source has received `n` valid packets.
fn wait_for_packets(source: &UdpTactileSource, n: u64) -> TestResult {
    let deadline = Instant::now() + Duration::from_secs(2);
    while source.packets_received() < n {
        if Instant::now() > deadline {
            return Err(format!("only {} packets arrived", source.packets_received()).into());
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(())
}

/// A wrench as it arrives: the packet carries f32.
fn as_sent(wrench: [f64; 12]) -> [f64; 12] {
    wrench.map(|v| f64::from(v as f32))
}

fn link(
    config: TactileUdpConfig,
) -> Result<(UdpTactileSource, TactileSender), Box<dyn std::error::Error>> {
    let source = UdpTactileSource::bind("127.0.0.1:0", config, IntakeConfig::default())?;
    let sender = TactileSender::connect(&source.local_addr().to_string())?;
    Ok((source, sender))
}

#[test]
fn a_calibrated_input_returns_offset_and_gain_corrected_frames() -> TestResult {
    use torl_hw::tactile_cal::{Offsets, PadCalibration};
    let (source, sender) = link(TactileUdpConfig::default())?;
    let mut offset = [0.0; 12];
    offset[2] = 0.25;
    let cal = PadCalibration::new(
        Offsets {
            wrench: offset,
            taxels_n: vec![[0.0, 0.0, 0.25 / 48.0]; TAXEL_COUNT],
            noise_std_n: [0.0; 2],
        },
        [1.25, 0.5],
        1.0,
    );
    let mut source = source.with_calibration(cal);
    let mut wrench = [0.0; 12];
    wrench[2] = 1.5;
    wrench[8] = 1.0;
    sender.send(&TactilePacket {
        stamp_s: 1.0,
        seq: None,
        session: 0,
        wrench,
        taxels_n: Some(vec![[0.0, 0.0, 1.5 / 48.0]; TAXEL_COUNT]),
    })?;
    wait_for_packets(&source, 1)?;
    let frame = source.latest(5.0).ok_or("no fresh frame")?;
    // (1.5 − 0.25) / 1.25 on the left, 1.0 / 0.5 on the right.
    assert!((frame.wrench[2] - 1.0).abs() < 1e-6, "{}", frame.wrench[2]);
    assert!((frame.wrench[8] - 2.0).abs() < 1e-6, "{}", frame.wrench[8]);
    let left: f64 = frame.taxels_n[..48].iter().map(|t| t[2]).sum();
    assert!((left - 1.0).abs() < 1e-5, "{left}");
    Ok(())
}

#[test]
fn loopback_round_trip_with_and_without_taxels() -> TestResult {
    let (mut source, sender) = link(TactileUdpConfig::default())?;
    assert_ne!(source.local_addr().port(), 0);
    assert_eq!(source.latest(0.0), None, "nothing received yet");

    let packet = SyntheticGripConfig::default().packet(42.0, 0.03);
    sender.send(&packet)?;
    wait_for_packets(&source, 1)?;
    let frame = source.latest(100.0).ok_or("no fresh frame")?;
    assert_eq!(frame.wrench, as_sent(packet.wrench));
    assert!(frame.taxels_n.is_empty());
    assert!(
        frame.stamp_s <= 100.0 && frame.stamp_s > 99.9,
        "host receive time on the caller's clock, got {}",
        frame.stamp_s
    );
    let (kept, _age) = source.latest_packet().ok_or("no packet")?;
    assert_eq!(kept.stamp_s, 42.0, "the sender's stamp is kept");

    let with_taxels = TactilePacket {
        stamp_s: 43.0,
        seq: None,
        session: 0,
        wrench: [0.5; 12],
        taxels_n: Some(vec![[0.25, -0.5, 1.0]; TAXEL_COUNT]),
    };
    sender.send(&with_taxels)?;
    wait_for_packets(&source, 2)?;
    let frame = source.latest(7.0).ok_or("no fresh frame")?;
    assert_eq!(frame.wrench, [0.5; 12]);
    assert_eq!(frame.taxels_n, vec![[0.25, -0.5, 1.0]; TAXEL_COUNT]);
    assert_eq!(source.malformed_packets(), 0);
    Ok(())
}

#[test]
fn old_samples_are_not_returned() -> TestResult {
    let (mut source, sender) = link(TactileUdpConfig { max_age_s: 0.05 })?;
    sender.send(&SyntheticGripConfig::default().packet(1.0, 0.0))?;
    wait_for_packets(&source, 1)?;
    assert!(source.latest(1.0).is_some());
    std::thread::sleep(Duration::from_millis(80));
    assert_eq!(source.latest(1.0), None, "older than max_age_s");
    assert!(source.latest_packet().is_some(), "still kept, just stale");
    Ok(())
}

#[test]
fn malformed_packets_are_counted_and_dropped() -> TestResult {
    let (mut source, sender) = link(TactileUdpConfig::default())?;
    let good = SyntheticGripConfig::default().packet(1.0, 0.02);
    sender.send(&good)?;
    wait_for_packets(&source, 1)?;
    sender.send_bytes(b"not a tactile packet")?;
    sender.send_bytes(&[])?;
    let mut bad_version = encode_packet(&good, None)?;
    bad_version[4] = 9;
    sender.send_bytes(&bad_version)?;
    let marker = SyntheticGripConfig::default().packet(2.0, 0.01);
    sender.send(&marker)?;
    wait_for_packets(&source, 2)?;
    assert_eq!(source.malformed_packets(), 3);
    let frame = source.latest(5.0).ok_or("no fresh frame")?;
    assert_eq!(
        frame.wrench,
        as_sent(marker.wrench),
        "the valid packets still count"
    );
    Ok(())
}

/// Waits until `pred` holds on the monitor's counters; returns how long that took.
fn until(m: &TactileMonitor, pred: impl Fn(&IntakeCounters) -> bool) -> Result<Duration, String> {
    let t0 = Instant::now();
    while !pred(&m.counters()) {
        if t0.elapsed() > Duration::from_secs(2) {
            return Err(format!("counters never got there: {:?}", m.counters()));
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    Ok(t0.elapsed())
}

fn marked(level: f64, seq: Option<u64>) -> TactilePacket {
    TactilePacket {
        stamp_s: 1.0,
        seq,
        session: 0,
        wrench: [level; 12],
        taxels_n: None,
    }
}

#[test]
fn a_second_sender_on_the_port_is_dropped_and_announced_once() -> TestResult {
    let (mut source, first) = link(TactileUdpConfig::default())?;
    let monitor = source.monitor();
    first.send(&marked(1.0, None))?;
    wait_for_packets(&source, 1)?;
    let first_addr = first.local_addr()?;
    assert_eq!(monitor.peer(), Some(first_addr));
    assert_eq!(monitor.take_notices(), vec![Notice::Locked(first_addr)]);
    let second = TactileSender::connect(&source.local_addr().to_string())?;
    for _ in 0..5 {
        second.send(&marked(99.0, None))?;
    }
    let reaction = until(&monitor, |c| c.foreign == 5)?;
    assert_eq!(
        source.latest(1.0).ok_or("no fresh frame")?.wrench,
        [1.0; 12]
    );
    let notices = monitor.take_notices();
    assert_eq!(notices.len(), 1, "{notices:?}");
    assert!(
        notices[0].to_string().contains("second sender"),
        "{}",
        notices[0]
    );
    first.send(&marked(2.0, None))?;
    wait_for_packets(&source, 2)?;
    assert_eq!(
        source.latest(1.0).ok_or("no fresh frame")?.wrench,
        [2.0; 12]
    );
    eprintln!("second sender: 5 datagrams dropped within {reaction:?}");
    Ok(())
}

#[test]
fn replayed_and_reordered_packets_are_refused_and_counted() -> TestResult {
    let (mut source, sender) = link(TactileUdpConfig::default())?;
    let monitor = source.monitor();
    let send =
        |level: f64, seq: u64| sender.send_bytes(&encode_packet(&marked(level, Some(seq)), None)?);
    send(0.0, 0)?;
    send(3.0, 3)?;
    wait_for_packets(&source, 2)?;
    assert_eq!(monitor.counters().lost, 2);
    send(2.0, 2)?; // late: older than the sample in use
    send(3.5, 3)?; // a replay of the newest
    let reaction = until(&monitor, |c| c.reordered == 1 && c.replayed == 1)?;
    assert_eq!(
        source.latest(1.0).ok_or("no fresh frame")?.wrench,
        [3.0; 12]
    );
    let c = monitor.counters();
    assert_eq!((c.accepted, c.lost, c.reordered, c.replayed), (2, 1, 1, 1));
    eprintln!("replay and reorder refused within {reaction:?}");
    Ok(())
}

#[test]
fn with_a_key_only_tagged_packets_from_the_keyholder_count() -> TestResult {
    let key = PacketKey::new(b"the rig's shared secret").ok_or("short key")?;
    let mut source = UdpTactileSource::bind(
        "127.0.0.1:0",
        TactileUdpConfig::default(),
        IntakeConfig {
            key: Some(key.clone()),
            ..IntakeConfig::default()
        },
    )?;
    let monitor = source.monitor();
    let target = source.local_addr().to_string();
    let wrong = TactileSender::connect_from(
        &target,
        None,
        Some(PacketKey::new(b"some other secret key").ok_or("short key")?),
    )?;
    let plain = TactileSender::connect(&target)?;
    wrong.send(&marked(9.0, None))?;
    plain.send(&marked(8.0, None))?;
    let reaction = until(&monitor, |c| c.unauthenticated == 2)?;
    assert!(
        source.latest(1.0).is_none(),
        "an unauthenticated sample got through"
    );
    assert_eq!(monitor.peer(), None, "nobody took the lock");
    let good = TactileSender::connect_from(&target, None, Some(key))?;
    good.send(&marked(1.0, None))?;
    wait_for_packets(&source, 1)?;
    assert_eq!(
        source.latest(1.0).ok_or("no fresh frame")?.wrench,
        [1.0; 12]
    );
    eprintln!("wrong key and untagged refused within {reaction:?}");
    Ok(())
}
