//! Arbitrary bytes through the link decoder: the frame accumulator, COBS, the CRC and the
//! postcard decoding of both message types. Nothing may panic; whatever decodes must
//! re-encode to a frame that decodes to the same message.
#![no_main]

use libfuzzer_sys::fuzz_target;
use sapo_core::wire::frame::{
    decode_frame, decode_msg, encode_frame, encode_msg, max_frame_len, Feed, FrameAccumulator,
};
use sapo_core::wire::msg::{Reply, Request, REPLY_MAX_SIZE, REQUEST_MAX_SIZE};

fuzz_target!(|data: &[u8]| {
    // The raw frame decoder on the whole input.
    let mut whole = data.to_vec();
    let _ = decode_frame(&mut whole);
    // The input as a payload inside a valid frame, so that the message decoders see it past
    // the CRC.
    let mut framed = vec![0u8; max_frame_len(data.len())];
    if let Ok(n) = encode_frame(data, &mut framed) {
        let mut f2 = framed[..n].to_vec();
        let _ = decode_msg::<Request>(&mut framed[..n]);
        let _ = decode_msg::<Reply>(&mut f2);
    }
    // The stream path: accumulate, decode as a request and as a reply.
    let mut acc: Box<FrameAccumulator<{ max_frame_len(REQUEST_MAX_SIZE) }>> = Box::default();
    let mut rest = data;
    loop {
        match acc.feed(rest) {
            Feed::Pending => break,
            Feed::Oversize { consumed } => rest = &rest[consumed..],
            Feed::Frame { consumed, frame } => {
                let mut copy = frame.to_vec();
                if let Ok(req) = decode_msg::<Request>(frame) {
                    let mut scratch = vec![0u8; REQUEST_MAX_SIZE];
                    let mut out = vec![0u8; max_frame_len(REQUEST_MAX_SIZE)];
                    let n = encode_msg(&req, &mut scratch, &mut out)
                        .expect("a decoded request re-encodes");
                    let back: Request = decode_msg(&mut out[..n]).expect("and decodes again");
                    // NaN payloads compare unequal; compare the bytes instead.
                    let b1 = postcard::to_allocvec(&req);
                    let b2 = postcard::to_allocvec(&back);
                    assert_eq!(b1.ok(), b2.ok());
                }
                if let Ok(rep) = decode_msg::<Reply>(&mut copy) {
                    let mut scratch = vec![0u8; REPLY_MAX_SIZE];
                    let mut out = vec![0u8; max_frame_len(REPLY_MAX_SIZE)];
                    encode_msg(&rep, &mut scratch, &mut out).expect("a decoded reply re-encodes");
                }
                rest = &rest[consumed..];
            }
        }
    }
});
