"""The contract between the ground station (`gcs`) and the vehicles (`sim_vehicles`).

Everything both sides must agree on, and nothing else: the two never import each other, they
talk only over MAVLink and zenoh, and each takes the shared rules from here.

- `keys`: zenoh key expressions;
- `messages`: the versioned state, mission and wind-forecast payloads, encode and strict decode;
- `bus`: the zenoh session both sides open (default configuration, typed publish/subscribe
  that counts and drops what does not decode);
- `modes`: PX4's custom-mode encoding in HEARTBEAT and MAV_CMD_DO_SET_MODE;
- `statustext`: the STATUSTEXT texts a vehicle sends and the station reads, as formatter + parser pairs;
- `ports`: the UDP port layout (PX4 SITL's multi-vehicle convention);
- `datagrams`: MAVLink over UDP, each datagram parsed on its own;
- `avoiders`: the onboard avoiders' names and their UTM_AVOIDER parameter codes.
"""
