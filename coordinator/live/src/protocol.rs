//! Foxglove's WebSocket protocol (`foxglove.websocket.v1`, the one Foxglove's app and
//! `@foxglove/ws-protocol` speak): the server's JSON messages, the client's requests, and the
//! binary frame of one message.

use records::mcap::ChannelSpec;
use serde_json::{json, Value};

/// The subprotocol a client must offer.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";

/// The first message to a client: who serves.
pub fn server_info(name: &str) -> String {
    json!({
        "op": "serverInfo",
        "name": name,
        "capabilities": [],
        "supportedEncodings": [],
        "metadata": {},
        "sessionId": name,
    })
    .to_string()
}

/// Every channel, numbered from 1 in `channels`' order (id = index + 1).
pub fn advertise(channels: &[ChannelSpec]) -> String {
    let channels: Vec<Value> = channels
        .iter()
        .enumerate()
        .map(|(index, channel)| {
            json!({
                "id": index + 1,
                "topic": channel.topic,
                "encoding": "json",
                "schemaName": channel.schema_name,
                "schema": channel.schema,
                "schemaEncoding": "jsonschema",
            })
        })
        .collect();
    json!({"op": "advertise", "channels": channels}).to_string()
}

/// What a client asks.
#[derive(Debug, PartialEq, Eq)]
pub enum Request {
    /// (subscription id, channel index) pairs.
    Subscribe(Vec<(u32, usize)>),
    Unsubscribe(Vec<u32>),
    /// Anything else (parameters, services...: not served).
    Other,
}

/// A client's text message, or `None` if it is not JSON with an `op`.
pub fn parse_request(text: &str) -> Option<Request> {
    let value: Value = serde_json::from_str(text).ok()?;
    let number = |v: &Value| v.as_u64().and_then(|n| u32::try_from(n).ok());
    Some(match value.get("op")?.as_str()? {
        "subscribe" => Request::Subscribe(
            value
                .get("subscriptions")?
                .as_array()?
                .iter()
                .filter_map(|s| {
                    let id = number(s.get("id")?)?;
                    let channel = number(s.get("channelId")?)?.checked_sub(1)?;
                    Some((id, channel as usize))
                })
                .collect(),
        ),
        "unsubscribe" => Request::Unsubscribe(
            value
                .get("subscriptionIds")?
                .as_array()?
                .iter()
                .filter_map(number)
                .collect(),
        ),
        _ => Request::Other,
    })
}

/// A message's binary frame: opcode 1, the subscription, the time in ns, the payload.
pub fn message_frame(subscription: u32, time_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut frame = Vec::with_capacity(13 + payload.len());
    frame.push(1);
    frame.extend_from_slice(&subscription.to_le_bytes());
    frame.extend_from_slice(&time_ns.to_le_bytes());
    frame.extend_from_slice(payload);
    frame
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subscriptions_name_channels_by_their_advertised_id() {
        let request =
            r#"{"op":"subscribe","subscriptions":[{"id":7,"channelId":1},{"id":8,"channelId":3}]}"#;
        assert_eq!(
            parse_request(request),
            Some(Request::Subscribe(vec![(7, 0), (8, 2)]))
        );
        assert_eq!(
            parse_request(r#"{"op":"unsubscribe","subscriptionIds":[7]}"#),
            Some(Request::Unsubscribe(vec![7]))
        );
        assert_eq!(
            parse_request(r#"{"op":"getParameters"}"#),
            Some(Request::Other)
        );
        assert_eq!(parse_request("not json"), None);
    }

    #[test]
    fn a_frame_is_opcode_subscription_time_payload_little_endian() {
        let frame = message_frame(0x0102_0304, 5, b"{}");
        assert_eq!(frame, [1, 4, 3, 2, 1, 5, 0, 0, 0, 0, 0, 0, 0, b'{', b'}']);
    }

    #[test]
    fn channels_are_advertised_from_one() {
        let channels = records::mcap::run_channels(2);
        let advertised: Value = serde_json::from_str(&advertise(&channels)).expect("JSON");
        let first = &advertised["channels"][0];
        assert_eq!(first["id"], 1);
        assert_eq!(first["topic"], "/agent_1/state");
        assert_eq!(
            advertised["channels"].as_array().map(Vec::len),
            Some(channels.len())
        );
    }
}
