//! The contract's layout, kept in one table: every message's versioned type name, its size,
//! alignment and field offsets. A process refuses a service whose type name, size or alignment
//! differ from its own, but a message changed in place (a field moved, resized or added without
//! a new `.vN`) would be misread by a process of the old build with the same name. So a change
//! of layout must come with a new type name, and this table says which layout each name has.

use std::mem::{align_of, offset_of, size_of};

use iceoryx2::prelude::ZeroCopySend;
use ipc_types::{
    AgentStateMsg, CommandKind, CommandMsg, FleetInfoMsg, LinkMaskMsg, ReferenceMsg, RunMode,
};

/// One message type as it stands in this build.
#[derive(Debug, PartialEq)]
struct Layout {
    type_name: &'static str,
    size: usize,
    align: usize,
    /// (field, offset in bytes); empty for the enums.
    fields: Vec<(&'static str, usize)>,
}

fn layout_of<T: ZeroCopySend>(fields: Vec<(&'static str, usize)>) -> Layout {
    Layout {
        // SAFETY: type_name reads the name the derive attached; it has no preconditions.
        type_name: unsafe { <T as ZeroCopySend>::type_name() },
        size: size_of::<T>(),
        align: align_of::<T>(),
        fields,
    }
}

/// The layout each released type name stands for. Change a message: give it a new `.vN`
/// type name and a new row here (keep the old row's name out of the code).
fn released() -> Vec<Layout> {
    vec![
        Layout {
            type_name: "quadfleet.AgentState.v2",
            size: 192,
            align: 8,
            fields: vec![
                ("agent_id", 0),
                ("flags", 4),
                ("sequence", 8),
                ("tick", 16),
                ("send_time_ns", 24),
                ("plant", 32),
                ("integral", 128),
                ("control_effort", 176),
                ("thrust_saturations", 184),
            ],
        },
        Layout {
            type_name: "quadfleet.Reference.v2",
            size: 56,
            align: 8,
            fields: vec![("tick", 0), ("values", 8)],
        },
        Layout {
            type_name: "quadfleet.LinkMask.v1",
            size: 8 + 256 * 4 * 8,
            align: 8,
            fields: vec![("tick", 0), ("rows", 8)],
        },
        // v2: a bit per link instead of a matrix over agents.
        Layout {
            type_name: "quadfleet.LinkMask.v2",
            size: 8 + 65_536 / 8,
            align: 8,
            fields: vec![("tick", 0), ("up", 8)],
        },
        Layout {
            type_name: "quadfleet.CommandKind.v3",
            size: 4,
            align: 4,
            fields: vec![],
        },
        Layout {
            type_name: "quadfleet.RunMode.v1",
            size: 4,
            align: 4,
            fields: vec![],
        },
        Layout {
            type_name: "quadfleet.Command.v5",
            size: 272,
            align: 8,
            fields: vec![
                ("kind", 0),
                ("mode", 4),
                ("phase_groups", 8),
                ("_padding", 12),
                ("sequence", 16),
                ("tick", 24),
                ("start_time_ns", 32),
                ("time_scale", 40),
                ("agents", 48),
                ("resume", 80),
            ],
        },
        // v6: 1,024 agents in the bitset.
        Layout {
            type_name: "quadfleet.Command.v6",
            size: 368,
            align: 8,
            fields: vec![
                ("kind", 0),
                ("mode", 4),
                ("phase_groups", 8),
                ("_padding", 12),
                ("sequence", 16),
                ("tick", 24),
                ("start_time_ns", 32),
                ("time_scale", 40),
                ("agents", 48),
                ("resume", 176),
            ],
        },
        Layout {
            type_name: "quadfleet.FleetInfo.v1",
            size: 2088,
            align: 8,
            fields: vec![
                ("coordinator_pid", 0),
                ("agent_count", 4),
                ("loop_rate_hz", 8),
                ("duration_s", 16),
                ("time_scale", 24),
                ("start_time_ns", 32),
                ("scenario_path", 40),
                ("out_dir", 40 + 1024),
            ],
        },
        // v2: the hosts file of a fleet across hosts.
        Layout {
            type_name: "quadfleet.FleetInfo.v2",
            size: 3112,
            align: 8,
            fields: vec![
                ("coordinator_pid", 0),
                ("agent_count", 4),
                ("loop_rate_hz", 8),
                ("duration_s", 16),
                ("time_scale", 24),
                ("start_time_ns", 32),
                ("scenario_path", 40),
                ("out_dir", 40 + 1024),
                ("hosts_path", 40 + 2 * 1024),
            ],
        },
    ]
}

fn current() -> Vec<Layout> {
    vec![
        layout_of::<AgentStateMsg>(vec![
            ("agent_id", offset_of!(AgentStateMsg, agent_id)),
            ("flags", offset_of!(AgentStateMsg, flags)),
            ("sequence", offset_of!(AgentStateMsg, sequence)),
            ("tick", offset_of!(AgentStateMsg, tick)),
            ("send_time_ns", offset_of!(AgentStateMsg, send_time_ns)),
            ("plant", offset_of!(AgentStateMsg, plant)),
            ("integral", offset_of!(AgentStateMsg, integral)),
            ("control_effort", offset_of!(AgentStateMsg, control_effort)),
            (
                "thrust_saturations",
                offset_of!(AgentStateMsg, thrust_saturations),
            ),
        ]),
        layout_of::<ReferenceMsg>(vec![
            ("tick", offset_of!(ReferenceMsg, tick)),
            ("values", offset_of!(ReferenceMsg, values)),
        ]),
        layout_of::<LinkMaskMsg>(vec![
            ("tick", offset_of!(LinkMaskMsg, tick)),
            ("up", offset_of!(LinkMaskMsg, up)),
        ]),
        layout_of::<CommandKind>(vec![]),
        layout_of::<RunMode>(vec![]),
        layout_of::<CommandMsg>(vec![
            ("kind", offset_of!(CommandMsg, kind)),
            ("mode", offset_of!(CommandMsg, mode)),
            ("phase_groups", offset_of!(CommandMsg, phase_groups)),
            ("_padding", offset_of!(CommandMsg, _padding)),
            ("sequence", offset_of!(CommandMsg, sequence)),
            ("tick", offset_of!(CommandMsg, tick)),
            ("start_time_ns", offset_of!(CommandMsg, start_time_ns)),
            ("time_scale", offset_of!(CommandMsg, time_scale)),
            ("agents", offset_of!(CommandMsg, agents)),
            ("resume", offset_of!(CommandMsg, resume)),
        ]),
        layout_of::<FleetInfoMsg>(vec![
            ("coordinator_pid", offset_of!(FleetInfoMsg, coordinator_pid)),
            ("agent_count", offset_of!(FleetInfoMsg, agent_count)),
            ("loop_rate_hz", offset_of!(FleetInfoMsg, loop_rate_hz)),
            ("duration_s", offset_of!(FleetInfoMsg, duration_s)),
            ("time_scale", offset_of!(FleetInfoMsg, time_scale)),
            ("start_time_ns", offset_of!(FleetInfoMsg, start_time_ns)),
            ("scenario_path", offset_of!(FleetInfoMsg, scenario_path)),
            ("out_dir", offset_of!(FleetInfoMsg, out_dir)),
            ("hosts_path", offset_of!(FleetInfoMsg, hosts_path)),
        ]),
    ]
}

#[test]
fn every_message_has_the_layout_its_type_name_was_released_with() {
    let released = released();
    for layout in current() {
        let Some(known) = released.iter().find(|r| r.type_name == layout.type_name) else {
            panic!(
                "{} is not in the table of released layouts: add its row ({layout:?})",
                layout.type_name
            );
        };
        assert_eq!(
            &layout, known,
            "{} changed its layout without a new type name: give it the next `.vN` in \
             ipc_types and a row of its own here",
            layout.type_name
        );
    }
}

#[test]
fn type_names_are_versioned_and_unique() {
    let names: Vec<&str> = current().iter().map(|l| l.type_name).collect();
    for name in &names {
        let version = name.rsplit_once(".v").map(|(_, v)| v);
        assert!(
            name.starts_with("quadfleet.") && version.is_some_and(|v| v.parse::<u32>().is_ok()),
            "{name}: type names are quadfleet.<Name>.v<N>"
        );
        assert_eq!(
            names.iter().filter(|n| *n == name).count(),
            1,
            "{name} twice"
        );
    }
}
