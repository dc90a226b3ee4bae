//! `grasp bench`: the transport (zero-copy iceoryx2 frames vs a copying Unix socket,
//! process to process) and the pipeline (the stages as processes under the supervisor
//! vs the same `stages` code as threads of one process).

pub mod pipeline;
pub mod transport;
