//! MAVLink telemetry recording (.tlog) and controller CSV logs. (Being written.)
