//! The generated dm_env_rpc v1 messages and gRPC stubs (see `build.rs`), in the protobuf
//! package layout the generated code refers to (`super::super::google::rpc::Status`).

#![allow(clippy::all, clippy::pedantic, missing_docs, rustdoc::all)]

pub mod dm_env_rpc {
    pub mod v1 {
        tonic::include_proto!("dm_env_rpc.v1");
    }
}

pub mod google {
    pub mod rpc {
        tonic::include_proto!("google.rpc");
    }
}

pub use dm_env_rpc::v1::*;
