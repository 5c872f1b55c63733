//! The tachymeter: the subset of Leica GeoCOM (ASCII protocol) the rig needs.
//!
//! Request `[LF]%R1Q,<rpc>[,<trid>]:[<p0>,<p1>,…]` CR LF, reply
//! `%R1P,<rc_com>[,<trid>]:<rc>[,<v0>,…]` CR LF. Strings are in double
//! quotes, bytes in single quotes as two hex digits, doubles plain decimals,
//! enums and booleans integers. Angles are radians: Hz a whole-circle
//! bearing clockwise from north, V the zenith angle.
//!
//! Both sides live here, split by role:
//! - [`codes`]: RPC numbers, measurement programs, return codes;
//! - [`wire`]: values, the tokenizer and the request and reply line
//!   formats, with typed [`DecodeError`]s;
//! - [`message`]: the typed requests and reply values;
//! - [`device`]: [`Request::from_raw`] for the device side (the emulator);
//! - [`driver`]: the host driver [`GeoCom`].

pub mod codes;
pub mod device;
pub mod driver;
pub mod message;
pub mod wire;

pub use codes::{ReturnCode, rpc, tmc};
pub use device::RequestError;
pub use driver::{GeoCom, GeoComConfig, GeoComError};
pub use message::{Coordinate, DistanceAngle, Request, SimpleMeasurement, SwVersion};
pub use wire::{
    DecodeError, RawReply, RawRequest, Token, Value, format_reply, format_unavailable,
    parse_reply_line, parse_request_line,
};

#[cfg(test)]
mod tests;
