//! gazexr's YARP layer: its parsers under hostile input (`yarp_fuzz`; the
//! committed `cargo fuzz` corpora of every outside-facing parser, traces and
//! config included, in `fuzz_corpus`), then
//! against real YARP 3.5 on the loopback network of `.ci/yarp.sh start`
//! (`yarp_peer`: the protocol and ports; `yarp_robot`: `gazexr robot` run
//! as a user runs it). Without that network the peer tests skip, except
//! under CI (env `CI` set), where they fail. They take one lock
//! (`gazexr_test_support::yarp::NETWORK`): they share one head.

mod fuzz_corpus;
mod yarp_face;
mod yarp_fuzz;
mod yarp_hostile;
mod yarp_link;
mod yarp_peer;
mod yarp_robot;
