//! Every way a weight file can be wrong is refused with a typed error that
//! names the facts, never a panic.

use dreamflow_core::weight_file::layout::{
    config as coff, entry, header as hdr, CONFIG_LEN, HEADER_LEN,
};
use dreamflow_core::{Dtype, LoadError, Policy, Shape, WeightFile};
use dreamflow_testkit::fixture::{paper_spec, small_spec, FloatModel};
use dreamflow_testkit::writer::{entry_offset, refresh_crc, write_dfw, Tensor, TensorData};
use dreamflow_testkit::AlignedBuf;
use proptest::prelude::*;

fn small_bytes() -> Vec<u8> {
    FloatModel::seeded(small_spec(1), 1).to_dfw(Dtype::F32)
}

fn load(bytes: &[u8]) -> Result<(), LoadError> {
    let buf = AlignedBuf::new(bytes);
    let file = WeightFile::parse(buf.bytes())?;
    Policy::new(&file).map(|_| ())
}

fn edited(f: impl FnOnce(&mut Vec<u8>)) -> Result<(), LoadError> {
    let mut b = small_bytes();
    f(&mut b);
    refresh_crc(&mut b);
    load(&b)
}

#[test]
fn valid_file_loads() {
    load(&small_bytes()).unwrap();
}

#[test]
fn truncated_file() {
    let b = small_bytes();
    for cut in [
        0,
        10,
        HEADER_LEN - 1,
        HEADER_LEN + 5,
        b.len() / 2,
        b.len() - 1,
    ] {
        let err = load(&b[..cut]).unwrap_err();
        assert!(
            matches!(err, LoadError::Truncated { .. }),
            "cut {cut}: {err:?}"
        );
    }
}

#[test]
fn bad_magic_and_version() {
    let mut b = small_bytes();
    b[0] = b'X';
    assert_eq!(load(&b).unwrap_err(), LoadError::BadMagic);
    assert_eq!(
        edited(|b| b[hdr::VERSION_MAJOR] = 2).unwrap_err(),
        LoadError::UnsupportedVersion { major: 2, minor: 0 }
    );
    assert_eq!(
        edited(|b| b[hdr::VERSION_MINOR] = 1).unwrap_err(),
        LoadError::UnsupportedVersion { major: 1, minor: 1 }
    );
}

#[test]
fn corrupt_byte_fails_checksum() {
    let mut b = small_bytes();
    let at = b.len() - 7;
    b[at] ^= 0x40;
    assert!(matches!(
        load(&b).unwrap_err(),
        LoadError::ChecksumMismatch { .. }
    ));
    let mut b = small_bytes();
    b[hdr::CRC32] ^= 1;
    assert!(matches!(
        load(&b).unwrap_err(),
        LoadError::ChecksumMismatch { .. }
    ));
}

#[test]
fn wrong_shape_names_tensor_and_both_shapes() {
    // Declare the first CFM layer one unit wider than the tensors are.
    let m = FloatModel::seeded(small_spec(1), 1);
    let tensors = m.tensors(|_, _| Dtype::F32);
    let mut spec = m.spec.clone();
    spec.networks[2][0].0 += 1;
    let err = load(&write_dfw(&spec, &tensors)).unwrap_err();
    match err {
        LoadError::ShapeMismatch {
            tensor,
            expected,
            found,
        } => {
            assert_eq!(tensor.as_str(), "cfm.0.weight");
            assert_eq!(expected, Shape::matrix(17, 16));
            assert_eq!(found, Shape::matrix(16, 16));
            let msg = err.to_string();
            assert!(
                msg.contains("cfm.0.weight")
                    && msg.contains("[17, 16]")
                    && msg.contains("[16, 16]"),
                "{msg}"
            );
        }
        e => panic!("{e:?}"),
    }
}

#[test]
fn missing_unexpected_and_duplicate_tensors() {
    let m = FloatModel::seeded(small_spec(1), 1);
    let mut t = m.tensors(|_, _| Dtype::F32);
    let removed = t.remove(3);
    match load(&write_dfw(&m.spec, &t)).unwrap_err() {
        LoadError::MissingTensor { tensor } => assert_eq!(tensor.as_str(), removed.name),
        e => panic!("{e:?}"),
    }
    let mut t = m.tensors(|_, _| Dtype::F32);
    t.push(Tensor {
        name: "actor.7.weight".into(),
        shape: vec![1],
        data: TensorData::F32(vec![0.0]),
    });
    match load(&write_dfw(&m.spec, &t)).unwrap_err() {
        LoadError::UnexpectedTensor { tensor } => assert_eq!(tensor.as_str(), "actor.7.weight"),
        e => panic!("{e:?}"),
    }
    let mut t = m.tensors(|_, _| Dtype::F32);
    t.push(t[0].clone());
    match load(&write_dfw(&m.spec, &t)).unwrap_err() {
        LoadError::DuplicateTensor { tensor } => {
            assert_eq!(tensor.as_str(), "local_encoder.0.weight")
        }
        e => panic!("{e:?}"),
    }
}

#[test]
fn non_finite_weights_are_refused() {
    for dtype in [Dtype::F32, Dtype::F16] {
        let m = FloatModel::seeded(small_spec(1), 1);
        let mut m2 = m.clone();
        m2.layers[1][0].0[5] = f32::NAN;
        match load(&m2.to_dfw(dtype)).unwrap_err() {
            LoadError::NonFiniteWeight { tensor, index } => {
                assert_eq!(tensor.as_str(), "context_encoder.0.weight");
                assert_eq!(index, 5);
            }
            e => panic!("{dtype:?}: {e:?}"),
        }
    }
    let mut m = FloatModel::seeded(small_spec(1), 1);
    m.layers[3][1].1[2] = f32::INFINITY;
    match load(&m.to_dfw(Dtype::I8)).unwrap_err() {
        LoadError::NonFiniteWeight { tensor, index } => {
            assert_eq!(tensor.as_str(), "actor.1.bias");
            assert_eq!(index, 2);
        }
        e => panic!("{e:?}"),
    }
}

#[test]
fn bias_must_be_f32_and_dtype_known() {
    let m = FloatModel::seeded(small_spec(1), 1);
    let mut t = m.tensors(|_, _| Dtype::F32);
    if let TensorData::F32(v) = &t[1].data {
        t[1].data = TensorData::F16(v.iter().map(|&x| half::f16::from_f32(x)).collect());
    }
    match load(&write_dfw(&m.spec, &t)).unwrap_err() {
        LoadError::DtypeMismatch { tensor, found } => {
            assert_eq!(tensor.as_str(), "local_encoder.0.bias");
            assert_eq!(found, 1);
        }
        e => panic!("{e:?}"),
    }
    let err = edited(|b| {
        let e = entry_offset(b, 0);
        b[e + entry::DTYPE] = 9;
    })
    .unwrap_err();
    assert!(
        matches!(err, LoadError::DtypeMismatch { found: 9, .. }),
        "{err:?}"
    );
}

#[test]
fn tensor_data_out_of_bounds_or_misaligned() {
    let err = edited(|b| {
        let e = entry_offset(b, 2);
        b[e + entry::DATA_OFFSET..e + entry::DATA_OFFSET + 8]
            .copy_from_slice(&(1u64 << 40).to_le_bytes());
    })
    .unwrap_err();
    assert!(matches!(err, LoadError::BadTensorData { .. }), "{err:?}");
    let err = edited(|b| {
        let e = entry_offset(b, 2);
        let off = u64::from_le_bytes(
            b[e + entry::DATA_OFFSET..e + entry::DATA_OFFSET + 8]
                .try_into()
                .unwrap(),
        );
        b[e + entry::DATA_OFFSET..e + entry::DATA_OFFSET + 8]
            .copy_from_slice(&(off + 4).to_le_bytes());
    })
    .unwrap_err();
    assert!(matches!(err, LoadError::BadTensorData { .. }), "{err:?}");
    let err = edited(|b| {
        let e = entry_offset(b, 2);
        b[e + entry::DATA_LEN] ^= 4;
    })
    .unwrap_err();
    assert!(matches!(err, LoadError::BadTensorData { .. }), "{err:?}");
}

#[test]
fn huge_dimensions_do_not_overflow() {
    // Found by the fuzzer: dims whose byte size overflows u64.
    let err = edited(|b| {
        let e = entry_offset(b, 0);
        b[e + entry::DIM0..e + entry::DIM0 + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        b[e + entry::DIM1..e + entry::DIM1 + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    })
    .unwrap_err();
    assert!(matches!(err, LoadError::BadTensorData { .. }), "{err:?}");
}

#[test]
fn configuration_errors_name_the_field() {
    let c = HEADER_LEN;
    let err = edited(|b| {
        b[c + coff::CFM_STEPS..c + coff::CFM_STEPS + 2].copy_from_slice(&500u16.to_le_bytes())
    })
    .unwrap_err();
    assert_eq!(
        err,
        LoadError::CapacityExceeded {
            what: "cfm_steps",
            value: 500,
            max: 64
        }
    );
    let err = edited(|b| {
        b[c + coff::CFM_STEPS..c + coff::CFM_STEPS + 2].copy_from_slice(&0u16.to_le_bytes())
    })
    .unwrap_err();
    assert_eq!(
        err,
        LoadError::InvalidField {
            field: "cfm_steps",
            value: 0
        }
    );
    let err = edited(|b| b[c + coff::ACTOR_INPUT] = 7).unwrap_err();
    assert_eq!(
        err,
        LoadError::InvalidField {
            field: "actor_input",
            value: 7
        }
    );
    let err = edited(|b| b[c + coff::UNKNOWN_POLICY] = 3).unwrap_err();
    assert_eq!(
        err,
        LoadError::InvalidField {
            field: "unknown_policy",
            value: 3
        }
    );
    let err = edited(|b| {
        b[c + coff::MAP_RESOLUTION..c + coff::MAP_RESOLUTION + 4]
            .copy_from_slice(&f32::NAN.to_le_bytes())
    })
    .unwrap_err();
    assert!(
        matches!(
            err,
            LoadError::InvalidField {
                field: "map_resolution",
                ..
            }
        ),
        "{err:?}"
    );
    let err = edited(|b| b[c + coff::OBS_DIM] += 1).unwrap_err();
    assert!(
        matches!(
            err,
            LoadError::Inconsistent {
                what: "obs_dim (sum of obs_term sizes)",
                ..
            }
        ),
        "{err:?}"
    );
    let err = edited(|b| b[c + coff::OBS_TERMS] = 99).unwrap_err();
    assert_eq!(
        err,
        LoadError::InvalidField {
            field: "obs_term.kind",
            value: 99
        }
    );
    let err = edited(|b| b[c + coff::NETWORKS] = 9).unwrap_err();
    assert_eq!(
        err,
        LoadError::CapacityExceeded {
            what: "n_layers",
            value: 9,
            max: 8
        }
    );
    let err = edited(|b| b[hdr::FLAGS] = 0x80).unwrap_err();
    assert_eq!(
        err,
        LoadError::InvalidField {
            field: "flags",
            value: 0x80
        }
    );
    let err = edited(|b| b[hdr::CONFIG_LEN] = (CONFIG_LEN - 1) as u8).unwrap_err();
    assert!(
        matches!(
            err,
            LoadError::InvalidField {
                field: "config_len",
                ..
            }
        ),
        "{err:?}"
    );
}

/// Counts and widths: zero is an invalid field (as for the dimensions),
/// above capacity is `CapacityExceeded` with the very bound checked, and
/// the message states that bound.
#[test]
fn counts_and_widths_state_the_bound_they_check() {
    let c = HEADER_LEN;
    // `u16` fields set in the configuration block (`n_layers` is a `u8`
    // followed by padding, so a `u16` zero sets it too).
    let cases: [(&[(usize, u16)], LoadError); 6] = [
        (
            &[(coff::N_OBS_TERMS, 0)],
            LoadError::InvalidField {
                field: "n_obs_terms",
                value: 0,
            },
        ),
        (
            &[(coff::N_OBS_TERMS, 17)],
            LoadError::CapacityExceeded {
                what: "n_obs_terms",
                value: 17,
                max: 16,
            },
        ),
        (
            &[(coff::NETWORKS, 0)],
            LoadError::InvalidField {
                field: "n_layers",
                value: 0,
            },
        ),
        (
            &[(coff::NETWORKS + 4, 0)],
            LoadError::InvalidField {
                field: "layer out_dim",
                value: 0,
            },
        ),
        (
            &[(coff::NETWORKS + 4, 1025)],
            LoadError::CapacityExceeded {
                what: "layer out_dim",
                value: 1025,
                max: 1024,
            },
        ),
        (
            &[(coff::MAP_ROWS, 100), (coff::MAP_COLS, 100)],
            LoadError::CapacityExceeded {
                what: "map_rows * map_cols",
                value: 10000,
                max: 4096,
            },
        ),
    ];
    for (fields, want) in cases {
        let err = edited(|b| {
            for &(at, v) in fields {
                b[c + at..c + at + 2].copy_from_slice(&v.to_le_bytes());
            }
        })
        .unwrap_err();
        assert_eq!(err, want);
        if let LoadError::CapacityExceeded { max, .. } = err {
            assert!(
                err.to_string().ends_with(&format!("capacity {max}")),
                "{err}"
            );
        }
    }
}

#[test]
fn inconsistent_network_output_is_refused() {
    let m = FloatModel::seeded(small_spec(1), 1);
    let mut spec = m.spec.clone();
    spec.networks[3].last_mut().unwrap().0 = 2;
    let err = load(&write_dfw(&spec, &m.tensors(|_, _| Dtype::F32))).unwrap_err();
    assert_eq!(
        err,
        LoadError::Inconsistent {
            what: "actor output (action_dim)",
            found: 2,
            expected: 3
        }
    );
}

#[test]
fn int8_input_wider_than_accumulator_bound_is_refused() {
    let mut spec = paper_spec(1);
    spec.map.rows = 40;
    spec.map.cols = 30; // 1200 inputs > 1024
    let m = FloatModel::seeded(spec, 1);
    let err = load(&m.to_dfw(Dtype::I8)).unwrap_err();
    assert_eq!(
        err,
        LoadError::CapacityExceeded {
            what: "int8 layer input width",
            value: 1200,
            max: 1024
        }
    );
    load(&m.to_dfw(Dtype::F32)).unwrap();
}

#[test]
fn misaligned_buffer_is_refused() {
    let b = small_bytes();
    let mut shifted = vec![0u8; 1];
    shifted.extend_from_slice(&b);
    let buf = AlignedBuf::new(&shifted);
    assert_eq!(
        WeightFile::parse(&buf.bytes()[1..]).unwrap_err(),
        LoadError::MisalignedBuffer
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]
    /// Random edits with the checksum refreshed reach the deep checks; the
    /// parser and binder must return, never panic.
    #[test]
    fn random_edits_never_panic(edits in proptest::collection::vec((0usize..4000, any::<u8>()), 1..6), cut in 0usize..5000) {
        let mut b = small_bytes();
        for (at, v) in edits {
            let n = b.len();
            b[at % n] = v;
        }
        refresh_crc(&mut b);
        let _ = load(&b);
        let n = cut.min(b.len());
        let _ = load(&b[..n]);
    }
}

#[test]
fn configuration_values_outside_their_plausible_range_are_refused() {
    use dreamflow_core::weight_file::config::{ranges, FloatRange};
    let c = HEADER_LEN;
    let obs = coff::OBS_TERMS;
    let cases: [(usize, FloatRange); 13] = [
        (coff::TAU_MAX_PERIOD, ranges::TAU_MAX_PERIOD),
        (coff::MAP_RESOLUTION, ranges::MAP_RESOLUTION),
        (coff::MAP_CENTER_X, ranges::MAP_CENTER_X),
        (coff::MAP_CENTER_Y, ranges::MAP_CENTER_Y),
        (coff::UNKNOWN_FILL, ranges::UNKNOWN_FILL),
        (coff::HEIGHT_CLIP_LO, ranges::HEIGHT_CLIP_LO),
        (coff::HEIGHT_CLIP_HI, ranges::HEIGHT_CLIP_HI),
        (coff::HEIGHT_SCALE, ranges::HEIGHT_SCALE),
        (coff::ACTION_SCALE, ranges::ACTION_SCALE),
        (coff::ACTION_SCALE + 8, ranges::ACTION_SCALE),
        (obs + 4, ranges::OBS_SCALE),
        (obs + 8, ranges::OBS_CLIP),
        (obs + coff::OBS_TERM_LEN + 8, ranges::OBS_CLIP),
    ];
    let set =
        |at: usize, v: f32| edited(|b| b[c + at..c + at + 4].copy_from_slice(&v.to_le_bytes()));
    for (at, r) in cases {
        let span = r.max - r.min;
        let mut outside = vec![r.max + span * 0.01, r.min - span * 0.01, 1e30, -1e30];
        if r.min_open {
            outside.push(r.min);
        }
        for v in outside {
            let err = set(at, v).unwrap_err();
            assert_eq!(
                err,
                LoadError::OutOfRange {
                    field: r.field,
                    bits: v.to_bits(),
                    range: r.text
                },
                "{} = {v}",
                r.field
            );
            assert_eq!(err.value(), Some(v));
            let line = err.to_string();
            assert!(
                line.contains(r.field) && line.contains(r.text) && !line.contains('\n'),
                "{line}"
            );
        }
        // The bounds themselves load (clip_lo's upper bound and clip_hi's
        // lower bound would break lo < hi: those are the ordering check's).
        let mut inside = vec![r.max];
        if !r.min_open {
            inside.push(r.min);
        }
        for v in inside {
            let res = set(at, v);
            match (r.field, res) {
                ("height_clip_lo", Err(LoadError::InvalidField { field, .. }))
                | ("height_clip_hi", Err(LoadError::InvalidField { field, .. }))
                    if field == "height_clip_hi" => {}
                (_, res) => res.unwrap_or_else(|e| panic!("{} = {v}: {e}", r.field)),
            }
        }
    }
    // Non-finite values stay `InvalidField`, before the range.
    let err = set(coff::ACTION_SCALE, f32::INFINITY).unwrap_err();
    assert!(
        matches!(
            err,
            LoadError::InvalidField {
                field: "action_scale",
                ..
            }
        ),
        "{err:?}"
    );
    assert_eq!(ranges::ALL.len(), 11);
}

#[test]
fn the_shipped_fixtures_are_within_the_ranges() {
    for spec in [small_spec(1), paper_spec(1)] {
        let b = FloatModel::seeded(spec, 1).to_dfw(Dtype::F32);
        load(&b).unwrap();
    }
}
