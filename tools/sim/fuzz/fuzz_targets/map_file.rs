//! Scenario-file decoders on arbitrary bytes. The input is split at its
//! first NUL: the YAML half before, the image half after (the whole input
//! is also tried as each). Every call must return a value or a typed error,
//! never panic; a decoded image must make a world of its size with finite
//! heights, under the fuzzed YAML's height mapping (any mode) when that
//! parses.
#![no_main]

use dreamflow_sim::map_file::{check_ground, decode_image, world_from, MapMeta};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let (yaml, image) = match data.iter().position(|&b| b == 0) {
        Some(k) => (&data[..k], &data[k + 1..]),
        None => (data, data),
    };
    let parsed = MapMeta::from_yaml(&String::from_utf8_lossy(yaml));
    let _ = MapMeta::from_yaml(&String::from_utf8_lossy(data));
    let _ = decode_image(data);
    if let Ok(img) = decode_image(image) {
        assert_eq!(img.pixels.len(), img.width as usize * img.height as usize);
        let meta = parsed.unwrap_or_else(|_| {
            MapMeta::from_yaml(
                "image: x.png\nresolution: 0.1\norigin: [0, 0, 0]\nheight_scale: 1\nnegate: 1\n",
            )
            .expect("valid YAML")
        });
        // A typed error (raw mode on a wide image) or a world.
        if let Ok(world) = world_from(&meta, &img) {
            assert_eq!(world.heights.len(), img.pixels.len());
            assert!(world.heights.iter().all(|h| h.is_finite()));
            let _ = check_ground(&world, 0.15);
        }
    }
});
