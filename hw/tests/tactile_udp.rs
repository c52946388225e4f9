//! The tactile UDP link over a real loopback socket: round trip, freshness, malformed packets.

use std::time::{Duration, Instant};
use torl_hw::tactile_udp::{
    SyntheticGripConfig, TAXEL_COUNT, TactilePacket, TactileSender, TactileSource,
    TactileUdpConfig, UdpTactileSource,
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
    let source = UdpTactileSource::bind("127.0.0.1:0", config)?;
    let sender = TactileSender::connect(&source.local_addr().to_string())?;
    Ok((source, sender))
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
    let mut bad_version = torl_hw::tactile_udp::encode_packet(&good)?;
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
