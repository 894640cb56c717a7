//! Fuzz the decoder: arbitrary bytes must never panic, and anything that decodes must
//! re-encode to exactly the bytes it came from (the codec has one encoding per message).
#![no_main]

use libfuzzer_sys::fuzz_target;
use vrgps_protocol::{FrameDecoder, decode_slice, encode};

fuzz_target!(|data: &[u8]| {
    if let Ok(message) = decode_slice(data) {
        let again = encode(&message).expect("a decoded message encodes");
        assert_eq!(again, data, "decode then encode changed the frame");
    }
    let mut stream = FrameDecoder::new();
    for chunk in data.chunks(7) {
        stream.push(chunk);
        while let Some(result) = stream.next_message() {
            if let Ok(message) = result {
                encode(&message).expect("a decoded message encodes");
            }
        }
    }
});
