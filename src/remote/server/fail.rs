//! A failed request: the google.rpc codes the server answers with and the one-line message.

use crate::remote::proto::environment_response::Payload as Resp;

// google.rpc.Code values.
pub(super) const INVALID_ARGUMENT: i32 = 3;
pub(super) const NOT_FOUND: i32 = 5;
pub(super) const ALREADY_EXISTS: i32 = 6;
pub(super) const RESOURCE_EXHAUSTED: i32 = 8;
pub(super) const FAILED_PRECONDITION: i32 = 9;
pub(super) const UNIMPLEMENTED: i32 = 12;

/// A failed request: a google.rpc code and a one-line message.
pub(super) struct Fail(pub(super) i32, pub(super) String);

pub(super) type Reply = Result<Resp, Fail>;

pub(super) fn fail<T>(code: i32, msg: impl Into<String>) -> Result<T, Fail> {
    Err(Fail(code, msg.into()))
}
