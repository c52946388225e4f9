//! The packet layouts, the freshness rule, the grip model and the receiver's settings.

#![allow(clippy::unwrap_used)]

use super::*;
use crate::types::WRENCH_DIM;

fn packet(taxels: bool) -> TactilePacket {
    TactilePacket {
        stamp_s: 1234.5678,
        seq: None,
        session: 0,
        wrench: std::array::from_fn(|i| i as f64 * 0.25 - 1.0),
        taxels_n: taxels.then(|| {
            (0..TAXEL_COUNT)
                .map(|i| [i as f64 * 0.5, -(i as f64), 0.125])
                .collect()
        }),
    }
}

#[test]
fn round_trip_without_taxels() {
    let p = packet(false);
    let bytes = encode_packet(&p, None).unwrap();
    assert_eq!(bytes.len(), PACKET_LEN_V1);
    assert_eq!(bytes.len(), 64);
    assert_eq!(&bytes[0..4], b"TRLT");
    assert_eq!(&bytes[4..8], &[1, 0, 0, 0]);
    assert_eq!(&bytes[8..16], &1234.5678_f64.to_le_bytes());
    assert_eq!(&bytes[16..20], &(-1.0_f32).to_le_bytes());
    assert_eq!(decode_packet(&bytes, None).unwrap(), p);
}

#[test]
fn round_trip_with_taxels() {
    let p = packet(true);
    let bytes = encode_packet(&p, None).unwrap();
    assert_eq!(bytes.len(), PACKET_LEN_V1 + TAXELS_LEN);
    assert_eq!(bytes.len(), 1216);
    assert_eq!(bytes[5], FLAG_TAXELS);
    // Taxel 1 starts right after the first taxel: x = 0.5.
    assert_eq!(&bytes[76..80], &0.5_f32.to_le_bytes());
    assert_eq!(decode_packet(&bytes, None).unwrap(), p);
}

#[test]
fn values_travel_as_f32() {
    let mut p = packet(false);
    p.wrench[3] = 0.1;
    let back = decode_packet(&encode_packet(&p, None).unwrap(), None).unwrap();
    assert_eq!(back.wrench[3], f64::from(0.1_f32));
    assert_eq!(back.stamp_s, p.stamp_s, "the stamp stays f64");
}

#[test]
fn wrong_length_names_expected_and_got() {
    let bytes = encode_packet(&packet(false), None).unwrap();
    assert_eq!(
        decode_packet(&bytes[..63], None),
        Err(PacketError::WrongLength {
            expected: 64,
            got: 63
        })
    );
    assert_eq!(
        decode_packet(&bytes[..3], None),
        Err(PacketError::WrongLength {
            expected: 64,
            got: 3
        })
    );
    assert_eq!(
        decode_packet(&[], None),
        Err(PacketError::WrongLength {
            expected: 64,
            got: 0
        })
    );
    let mut flagged = bytes.clone();
    flagged[5] = FLAG_TAXELS;
    let err = decode_packet(&flagged, None).unwrap_err();
    assert_eq!(
        err,
        PacketError::WrongLength {
            expected: 1216,
            got: 64
        }
    );
    assert!(err.to_string().contains("64 bytes, expected 1216"), "{err}");
    let with = encode_packet(&packet(true), None).unwrap();
    let mut longer = with.clone();
    longer.push(0);
    assert_eq!(
        decode_packet(&longer, None),
        Err(PacketError::WrongLength {
            expected: 1216,
            got: 1217
        })
    );
}

#[test]
fn header_errors_name_the_problem() {
    let good = encode_packet(&packet(false), None).unwrap();
    let mut b = good.clone();
    b[0..4].copy_from_slice(b"TRLX");
    let err = decode_packet(&b, None).unwrap_err();
    assert_eq!(err, PacketError::BadMagic { got: *b"TRLX" });
    assert!(err.to_string().contains("TRLX"), "{err}");

    let mut b = good.clone();
    b[4] = 3;
    let err = decode_packet(&b, None).unwrap_err();
    assert_eq!(err, PacketError::UnsupportedVersion { got: 3 });
    assert!(err.to_string().contains("version 3"), "{err}");

    let mut b = good.clone();
    b[5] = 0x05;
    let err = decode_packet(&b, None).unwrap_err();
    assert_eq!(
        err,
        PacketError::UnknownFlags {
            version: 1,
            flags: 0x05,
            unknown: 0x04
        }
    );
    assert!(err.to_string().contains("0x04"), "{err}");

    let mut b = good;
    b[6] = 0xFF;
    assert!(
        decode_packet(&b, None).is_ok(),
        "reserved bytes are ignored"
    );
}

#[test]
fn non_finite_values_are_named() {
    let good = encode_packet(&packet(true), None).unwrap();
    let mut b = good.clone();
    b[8..16].copy_from_slice(&f64::NAN.to_le_bytes());
    assert!(matches!(
        decode_packet(&b, None),
        Err(PacketError::NonFinite {
            field: PacketField::Stamp,
            ..
        })
    ));

    let mut b = good.clone();
    b[16 + 4 * 7..16 + 4 * 8].copy_from_slice(&f32::INFINITY.to_le_bytes());
    let err = decode_packet(&b, None).unwrap_err();
    assert!(matches!(
        err,
        PacketError::NonFinite {
            field: PacketField::Wrench(7),
            ..
        }
    ));
    assert!(err.to_string().contains("wrench[7] = inf"), "{err}");

    // taxels_n[5][2]: float index 5 * 3 + 2 after the wrench.
    let at = PACKET_LEN_V1 + 4 * (5 * 3 + 2);
    let mut b = good;
    b[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    let err = decode_packet(&b, None).unwrap_err();
    assert!(matches!(
        err,
        PacketError::NonFinite {
            field: PacketField::Taxel { taxel: 5, axis: 2 },
            ..
        }
    ));
    assert!(err.to_string().contains("taxels_n[5][2]"), "{err}");
}

#[test]
fn encoding_refuses_what_it_cannot_carry() {
    let mut p = packet(true);
    p.taxels_n = Some(vec![[0.0; 3]; 95]);
    assert_eq!(
        encode_packet(&p, None),
        Err(PacketError::WrongTaxelCount { got: 95 })
    );
    let mut p = packet(false);
    p.wrench[11] = f64::NAN;
    assert!(matches!(
        encode_packet(&p, None),
        Err(PacketError::NonFinite {
            field: PacketField::Wrench(11),
            ..
        })
    ));
    let mut p = packet(false);
    p.wrench[0] = 1e300;
    assert!(matches!(
        encode_packet(&p, None),
        Err(PacketError::NotF32 {
            field: PacketField::Wrench(0),
            ..
        })
    ));
    let mut p = packet(false);
    p.stamp_s = f64::INFINITY;
    assert!(matches!(
        encode_packet(&p, None),
        Err(PacketError::NonFinite {
            field: PacketField::Stamp,
            ..
        })
    ));
}

#[test]
fn decoding_is_total_on_arbitrary_bytes() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let good = encode_packet(&packet(true), None).unwrap();
    let key = PacketKey::new(&[3; 16]).unwrap();
    for _ in 0..2000 {
        let len = rng.random_range(0..1300);
        let mut b: Vec<u8> = (0..len).map(|_| rng.random()).collect();
        if rng.random_bool(0.5) {
            b = good.clone();
            let i = rng.random_range(0..b.len());
            b[i] = rng.random();
        }
        let _ = decode_packet(&b, None);
        let _ = decode_packet(&b, Some(&key));
    }
}

#[test]
fn freshness_rule_and_stamp_on_caller_clock() {
    let p = packet(false);
    let f = fresh_frame(&p, 0.03, 10.0, 0.1).unwrap();
    assert!((f.stamp_s - 9.97).abs() < 1e-12);
    assert_eq!(f.wrench, p.wrench);
    assert!(f.taxels_n.is_empty());
    assert!(fresh_frame(&p, 0.1, 10.0, 0.1).is_some());
    assert!(fresh_frame(&p, 0.1001, 10.0, 0.1).is_none());
    let t = packet(true);
    assert_eq!(
        fresh_frame(&t, 0.0, 1.0, 0.1).unwrap().taxels_n.len(),
        TAXEL_COUNT
    );
}

#[test]
fn synthetic_grip_squeezes_both_pads_along_z() {
    let cfg = SyntheticGripConfig::default();
    assert_eq!(cfg.contact_stroke_m, 0.04);
    assert_eq!(cfg.stiffness_n_per_m, 400.0);
    assert_eq!(cfg.wrench(0.05), [0.0; WRENCH_DIM]);
    assert_eq!(cfg.wrench(0.04), [0.0; WRENCH_DIM]);
    let w = cfg.wrench(0.03);
    let mut expected = [0.0; WRENCH_DIM];
    expected[2] = 4.0;
    expected[8] = 4.0;
    for (a, b) in w.iter().zip(&expected) {
        assert!((a - b).abs() < 1e-12, "{w:?}");
    }
    assert_eq!(synthetic_grip_wrench(f64::NAN, 0.04, 400.0), [0.0; 12]);
    let p = cfg.packet(2.0, 0.03);
    assert_eq!(p.wrench, w);
    assert!(p.taxels_n.is_none());
}

#[test]
fn config_default_and_validation() {
    assert_eq!(TactileUdpConfig::default().max_age_s, 0.1);
    let err = UdpTactileSource::bind(
        "127.0.0.1:0",
        TactileUdpConfig { max_age_s: 0.0 },
        IntakeConfig::default(),
    )
    .unwrap_err();
    assert!(matches!(
        err,
        TactileError::InvalidConfig {
            field: "max_age_s",
            ..
        }
    ));
}

#[test]
fn bind_error_names_the_address() {
    let err = UdpTactileSource::bind(
        "not-an-address",
        TactileUdpConfig::default(),
        IntakeConfig::default(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("not-an-address"), "{err}");
}

fn v2(taxels: bool, seq: u64) -> TactilePacket {
    TactilePacket {
        seq: Some(seq),
        session: 0xA1B2_C3D4,
        ..packet(taxels)
    }
}

#[test]
fn version_2_carries_the_sequence_number_and_session_after_the_stamp() {
    let p = v2(false, 0x0102_0304_0506_0708);
    let bytes = encode_packet(&p, None).unwrap();
    assert_eq!(bytes.len(), PACKET_LEN);
    assert_eq!(bytes.len(), 76);
    assert_eq!(&bytes[4..6], &[2, 0]);
    assert_eq!(&bytes[16..24], &0x0102_0304_0506_0708_u64.to_le_bytes());
    assert_eq!(&bytes[24..28], &0xA1B2_C3D4_u32.to_le_bytes());
    assert_eq!(&bytes[28..32], &(-1.0_f32).to_le_bytes());
    assert_eq!(decode_packet(&bytes, None).unwrap(), p);
    let t = v2(true, 5);
    let bytes = encode_packet(&t, None).unwrap();
    assert_eq!(bytes.len(), 76 + 1152);
    assert_eq!(decode_packet(&bytes, None).unwrap(), t);
}

#[test]
fn a_tag_covers_every_byte_before_it() {
    let key = PacketKey::new(b"sixteen byte key").unwrap();
    let p = v2(true, 9);
    let bytes = encode_packet(&p, Some(&key)).unwrap();
    assert_eq!(bytes.len(), 76 + 1152 + TAG_LEN);
    assert_eq!(bytes[5], FLAG_TAXELS | FLAG_TAG);
    assert_eq!(decode_packet(&bytes, Some(&key)).unwrap(), p);
    assert_eq!(
        decode_packet(&bytes, None).unwrap(),
        p,
        "without a key the tag is not checked"
    );
    for at in [0, 6, 16, 25, 30, 1000, bytes.len() - 1] {
        let mut b = bytes.clone();
        b[at] ^= 0x40;
        let r = decode_packet(&b, Some(&key));
        assert!(r.is_err(), "flipping byte {at} went unnoticed");
        if at >= 6 {
            assert_eq!(r, Err(PacketError::BadTag), "byte {at}");
        }
    }
    let other = PacketKey::new(b"another key, 16+").unwrap();
    assert_eq!(
        decode_packet(&bytes, Some(&other)),
        Err(PacketError::BadTag)
    );
    let plain = encode_packet(&p, None).unwrap();
    let err = decode_packet(&plain, Some(&key)).unwrap_err();
    assert_eq!(err, PacketError::Unauthenticated { version: 2 });
    assert!(err.to_string().contains("no tag"), "{err}");
    assert_eq!(
        encode_packet(&packet(false), Some(&key)),
        Err(PacketError::UnsignableVersion1)
    );
}

#[test]
fn a_key_file_is_hex_and_a_short_or_garbled_one_is_refused_by_name() {
    let dir = std::env::temp_dir().join(format!("torl-key-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = dir.join("good.key");
    std::fs::write(&good, "00112233445566778899aabbccddeeff0a\n").unwrap();
    let k = PacketKey::from_file(&good).unwrap();
    let mut expected: Vec<u8> = (0..16).map(|i| i * 0x11).collect();
    expected.push(0x0a);
    assert_eq!(k, PacketKey::new(&expected).unwrap());
    assert!(!format!("{k:?}").contains("0011"), "the key never prints");
    let short = dir.join("short.key");
    std::fs::write(&short, "a1b2c3d4").unwrap();
    let e = PacketKey::from_file(&short).unwrap_err().to_string();
    assert!(e.contains("short.key") && e.contains("4 bytes"), "{e}");
    for (name, text) in [
        ("odd.key", "abc"),
        ("text.key", "the rig's secret key, plain"),
    ] {
        let f = dir.join(name);
        std::fs::write(&f, text).unwrap();
        let e = PacketKey::from_file(&f).unwrap_err().to_string();
        assert!(
            e.contains(name) && e.contains("not a hexadecimal key"),
            "{e}"
        );
    }
    let e = PacketKey::from_file(&dir.join("missing.key"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing.key"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_peer_must_be_an_ip_and_port() {
    assert_eq!(
        parse_peer("192.168.1.20:9871").unwrap(),
        "192.168.1.20:9871".parse().unwrap()
    );
    for bad in ["192.168.1.20", "bridge.local:9871", "1.2.3.4:99999", ""] {
        let e = parse_peer(bad).unwrap_err().to_string();
        assert!(e.contains(&format!("`{bad}`")), "{e}");
    }
}
