//! What is on the bus right now: services, and which nodes publish or subscribe.

use crate::{Bus, BusError, Result, ports::service_name};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use messages::topics::Kind;
use std::collections::HashMap;

#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TopicPorts {
    pub publishers: Vec<String>,
    pub subscribers: Vec<String>,
}

/// Names of every publish-subscribe service in the domain.
pub fn service_names(cfg: &crate::Domain) -> Result<Vec<String>> {
    let mut names = Vec::new();
    ipc::Service::list(&cfg.0, |details| {
        if matches!(
            details.static_details.messaging_pattern(),
            iceoryx2::service::static_config::messaging_pattern::MessagingPattern::PublishSubscribe(
                _
            )
        ) {
            names.push(details.static_details.name().to_string());
        }
        CallbackProgression::Continue
    })
    .map_err(|e| BusError::Service {
        service: "(list)".into(),
        reason: format!("{e:?}"),
    })?;
    names.sort();
    names.dedup();
    Ok(names)
}

fn node_names(cfg: &crate::Domain) -> HashMap<iceoryx2::identifiers::UniqueNodeId, String> {
    let mut m = HashMap::new();
    let _ = Node::<ipc::Service>::list(&cfg.0, |state| {
        if let NodeState::Alive(v) = &state {
            let name = v
                .details()
                .as_ref()
                .map(|d| d.name().to_string())
                .unwrap_or_else(|| "?".into());
            m.insert(*v.id(), name);
        }
        CallbackProgression::Continue
    });
    m
}

macro_rules! ports_of {
    ($bus:expr, $topic:expr, $builder:expr) => {{
        let svc = $builder.open().map_err(|e| BusError::Service {
            service: $topic.to_string(),
            reason: format!("{e:?}"),
        })?;
        let names = node_names($bus.domain());
        let mut out = TopicPorts::default();
        let lookup = |id: &iceoryx2::identifiers::UniqueNodeId| {
            names.get(id).cloned().unwrap_or_else(|| "(dead)".into())
        };
        svc.dynamic_config().list_publishers(|p| {
            out.publishers.push(lookup(&p.node_id));
            CallbackProgression::Continue
        });
        svc.dynamic_config().list_subscribers(|s| {
            out.subscribers.push(lookup(&s.node_id));
            CallbackProgression::Continue
        });
        out
    }};
}

impl Bus {
    /// Publishers and subscribers of an existing topic, by node name.
    pub fn topic_ports(&self, topic: &str, kind: Kind) -> Result<TopicPorts> {
        let b = self.node().service_builder(&service_name(topic)?);
        use messages as m;
        Ok(match kind {
            Kind::Frame => ports_of!(
                self,
                topic,
                b.publish_subscribe::<[u8]>()
                    .user_header::<m::FrameHeader>()
            ),
            Kind::EllipseTrack => ports_of!(self, topic, b.publish_subscribe::<m::EllipseTrack>()),
            Kind::Pose3d => ports_of!(self, topic, b.publish_subscribe::<m::Pose3d>()),
            Kind::ArmVelocityCommand => {
                ports_of!(self, topic, b.publish_subscribe::<m::ArmVelocityCommand>())
            }
            Kind::ArmPoseTarget => {
                ports_of!(self, topic, b.publish_subscribe::<m::ArmPoseTarget>())
            }
            Kind::GripperCommand => {
                ports_of!(self, topic, b.publish_subscribe::<m::GripperCommand>())
            }
            Kind::ArmState => ports_of!(self, topic, b.publish_subscribe::<m::ArmState>()),
            Kind::HeadCommand => ports_of!(self, topic, b.publish_subscribe::<m::HeadCommand>()),
            Kind::HeadState => ports_of!(self, topic, b.publish_subscribe::<m::HeadState>()),
            Kind::GroundTruth => ports_of!(self, topic, b.publish_subscribe::<m::GroundTruth>()),
            Kind::SimToolPose => ports_of!(self, topic, b.publish_subscribe::<m::SimToolPose>()),
            Kind::ServoStatus => ports_of!(self, topic, b.publish_subscribe::<m::ServoStatus>()),
            Kind::BridgeStatus => {
                ports_of!(self, topic, b.publish_subscribe::<m::BridgeStatus>())
            }
            Kind::GraspSpec => ports_of!(self, topic, b.publish_subscribe::<m::GraspSpec>()),
            Kind::CalibPoint => {
                ports_of!(self, topic, b.publish_subscribe::<m::CalibPoint>())
            }
            Kind::Stamp => ports_of!(self, topic, b.publish_subscribe::<m::Stamp>()),
        })
    }
}
