//! Scenario-file decoders on arbitrary bytes: the YAML half and the image
//! half (PNG or PGM) must return a value or a typed error, never panic, and
//! a decoded image must make a world of its size.
#![no_main]

use dreamflow_sim::map_file::{decode_image, world_from, MapMeta};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = MapMeta::from_yaml(&String::from_utf8_lossy(data));
    if let Ok(img) = decode_image(data) {
        assert_eq!(img.pixels.len(), img.width as usize * img.height as usize);
        let meta = MapMeta::from_yaml(
            "image: x.png\nresolution: 0.1\norigin: [0, 0, 0]\nheight_scale: 1\nnegate: 1\n",
        )
        .expect("valid YAML");
        let world = world_from(&meta, &img);
        assert_eq!(world.heights.len(), img.pixels.len());
        assert!(world.heights.iter().all(|h| h.is_finite()));
    }
});
