--[[
rovctl deadman: an autopilot-side dead man's switch for rovctl's thruster commands.

Install (see hil/README.md, procedure 3): copy this file into the autopilot's scripts folder (APM/scripts on a
Pixhawk SD card; on BlueOS the scripts folder of the ArduSub firmware), set SCR_ENABLE = 1 and reboot the
autopilot. rovctl itself then sets SERVO1..8_FUNCTION = 94..101 (Script1..Script8) and SERVOn_TRIM = 1500
while it runs, and puts the saved motor functions back when it stops.

What it does
  rovctl sends RC_CHANNELS_OVERRIDE (id 70) every control cycle with the eight thruster PWMs in channels 1..8.
  For each fresh override from the GCS system id (MAV_GCS_SYSID, or SYSID_MYGCS on older firmware) AND from
  rovctl's component id (ROVCTL_COMPID below), this script writes override channel k to the output whose
  SERVOn_FUNCTION is Script k, with SRV_Channels:set_output_pwm_chan_timeout(). That call carries a hold time:
  ArduPilot's own main loop returns the output to its Script value 0 (= SERVOn_TRIM, neutral) when the hold
  runs out. Each fresh message re-arms the hold, so the thrusters follow rovctl while it talks and go to
  neutral about HOLD_MS after its last message, whatever happened: daemon crash, SIGKILL, Pi power cut, cable
  pulled, or this script stopping with an error (the revert is done by ArduPilot, not by the script).

Rules
  * Hold: a message re-arms the hold for HOLD_MS counted from when the autopilot RECEIVED it, so a message that
    sat in the queue while the scripting thread was late never stretches the hold; one older than HOLD_MS is
    dropped.
  * Per channel: 0 and 65535 mean "no command" (the output keeps its current hold or reverts). Values in
    PLAUSIBLE_MIN_US..PLAUSIBLE_MAX_US are clamped to PWM_MIN_US..PWM_MAX_US. Anything else is not a pulse
    width (a sender bug): that output is set to NEUTRAL_US and a warning is sent once.
  * Disarmed: every Script output is written NEUTRAL_US (with the hold) each cycle and overrides are discarded,
    so disarming gives neutral within one script period instead of waiting for the hold to run out.
  * Other senders (any other system id, or the GCS system id with another component id, e.g. a ground
    station's joystick path) are ignored.
  * MAVLink 2 truncates trailing zero bytes of a payload: bytes past the payload length read as 0.
  * A Lua error inside the loop is caught, reported once by STATUSTEXT, and the loop keeps running; while the
    script is broken the outputs fall back to neutral by themselves when the hold runs out.

Firmware: needs mavlink:receive_chan and SRV_Channels:set_output_pwm_chan_timeout (ArduPilot 2023 and later;
ArduSub 4.5 and master; 4.1.x has neither). ArduPilot's Lua is 5.4 with 32-bit numbers: millis() and the
receive timestamp are uint32_t userdata, so times are only ever subtracted from each other (wrapping) and the
small difference is turned into a number.

Never use MAV_CMD_DO_MOTOR_TEST or MOTOR_DETECT with this set-up: they stop the hold countdown.

Startup STATUSTEXT: exactly "rovctl deadman: running" (rovctl checks for this prefix). The same prefix is
repeated when a new rovctl session starts sending (first fresh accepted override after SESSION_GAP_MS of
silence, armed or not), so a daemon started long after the autopilot booted still sees that the script is
alive: "rovctl deadman: running, session from <sysid>/191".
]]

-- Sender filter: rovctl sends its overrides as (GCS system id, this component id).
-- 191 = MAV_COMP_ID_ONBOARD_COMPUTER, rovctl's component id.
local ROVCTL_COMPID = 191

local MSGID_RC_CHANNELS_OVERRIDE = 70
local CHANNELS = 8                  -- override channels 1..8 drive Script1..Script8
local SCRIPT1_FUNCTION = 94         -- SERVOn_FUNCTION value of Script1; Script k is 94 + k - 1

local HOLD_MS = 250                 -- output reverts to trim this long after the last fresh message
local RUN_PERIOD_MS = 10            -- loop period; a 20 Hz sender has a message waiting every other run
local MAP_REFRESH_MS = 500          -- re-read output functions and the GCS system id this often
local SESSION_GAP_MS = 1000         -- silence after which the next accepted message starts a new session
local QUEUE_DEPTH = 8               -- mavlink receive queue (messages); drained completely every run

local NEUTRAL_US = 1500
local PWM_MIN_US = 1100
local PWM_MAX_US = 1900
local PLAUSIBLE_MIN_US = 800        -- below this (and not 0) a value is not a servo pulse width
local PLAUSIBLE_MAX_US = 2200       -- above this (and not 65535) likewise
local NO_COMMAND_ZERO = 0
local NO_COMMAND_IGNORE = 65535

local SEV_ERROR = 3
local SEV_WARNING = 4
local SEV_INFO = 6
local TEXT_PREFIX = "rovctl deadman: "

-- Layout of the bytes returned by mavlink:receive_chan(): the C struct mavlink_message_t, 1-based.
--   1-2 checksum, 3 magic, 4 len, 5 incompat_flags, 6 compat_flags, 7 seq, 8 sysid, 9 compid,
--   10-12 msgid (24-bit little-endian), 13.. payload.
local BYTE_LEN = 4
local BYTE_SYSID = 8
local BYTE_COMPID = 9
local BYTE_MSGID = 10
local BYTE_PAYLOAD = 13
-- RC_CHANNELS_OVERRIDE payload in wire order (fields sorted by size): chan1_raw..chan8_raw as uint16
-- little-endian at payload offsets 0..15, then target_system (16), target_component (17), then the
-- MAVLink 2 extensions chan9_raw..chan18_raw (not used here).

-- State ------------------------------------------------------------------------------------------------------
local output_chan = {}              -- output_chan[k] = 0-based servo output whose function is Script k, or nil
local gcs_sysid = nil               -- nil until a GCS system id parameter has been read
local last_refresh = nil            -- millis() of the last map refresh (uint32 userdata)
local last_accept = nil             -- millis() of the last accepted override
local was_armed = false
local reported = {}                 -- one-shot reports, keyed by a short reason

local function report_once(key, severity, text)
    if not reported[key] then
        reported[key] = true
        gcs:send_text(severity, TEXT_PREFIX .. text)
    end
end

-- Milliseconds from `earlier` to `later` (both uint32 millis values); wraps correctly at 2^32.
local function elapsed_ms(later, earlier)
    local d = later - earlier
    if type(d) == "number" then
        return d
    end
    return d:toint()
end

-- Byte `i` of `msg`, or 0 when the string is shorter than that.
local function byte_or_zero(msg, i)
    return string.byte(msg, i) or 0
end

-- uint16 at 0-based payload `offset`; bytes at or past the payload length `len` read as 0 (MAVLink 2
-- truncation, and stale bytes after the payload in the C buffer must not count).
local function payload_u16(msg, len, offset)
    local lo, hi = 0, 0
    if offset < len then
        lo = byte_or_zero(msg, BYTE_PAYLOAD + offset)
    end
    if offset + 1 < len then
        hi = byte_or_zero(msg, BYTE_PAYLOAD + offset + 1)
    end
    return lo + 256 * hi
end

local function read_gcs_sysid()
    local id = param:get("MAV_GCS_SYSID")
    if id == nil then
        id = param:get("SYSID_MYGCS")
    end
    if id == nil then
        return nil
    end
    return math.floor(id + 0.5)
end

-- Output for a commanded value: nil = no command, else the PWM to write.
local function pwm_for(value)
    if value == NO_COMMAND_ZERO or value == NO_COMMAND_IGNORE then
        return nil
    end
    if value < PLAUSIBLE_MIN_US or value > PLAUSIBLE_MAX_US then
        report_once("implausible", SEV_WARNING, "implausible PWM " .. value .. ", output set neutral")
        return NEUTRAL_US
    end
    if value < PWM_MIN_US then
        return PWM_MIN_US
    end
    if value > PWM_MAX_US then
        return PWM_MAX_US
    end
    return value
end

-- Re-resolve which output carries Script k (rovctl changes SERVOn_FUNCTION after this script started) and
-- the GCS system id. A newly mapped function gets set_output_scaled(func, 0): that clears the "PWM was set"
-- state so an idle Script output computes its trim (neutral) rather than emitting no pulse.
local function refresh_map()
    local changed = false
    for k = 1, CHANNELS do
        local func = SCRIPT1_FUNCTION + k - 1
        local chan = SRV_Channels:find_channel(func)
        if chan ~= output_chan[k] then
            output_chan[k] = chan
            changed = true
            if chan ~= nil then
                SRV_Channels:set_output_scaled(func, 0)
            end
        end
    end
    local id = read_gcs_sysid()
    if id == nil then
        report_once("no_gcs_sysid", SEV_ERROR, "no MAV_GCS_SYSID or SYSID_MYGCS parameter, ignoring all overrides")
    elseif id ~= gcs_sysid then
        changed = true
    end
    gcs_sysid = id
    if changed then
        local mapped = {}
        for k = 1, CHANNELS do
            mapped[k] = output_chan[k] and tostring(output_chan[k] + 1) or "-"
        end
        gcs:send_text(SEV_INFO, string.format("%sScript1..8 on outputs %s, sender %s/%d", TEXT_PREFIX,
            table.concat(mapped, ","), tostring(gcs_sysid), ROVCTL_COMPID))
    end
end

local function write_all(pwm_us, hold_ms)
    for k = 1, CHANNELS do
        local chan = output_chan[k]
        if chan ~= nil then
            SRV_Channels:set_output_pwm_chan_timeout(chan, pwm_us, hold_ms)
        end
    end
end

-- Is this raw message an override from rovctl? Returns the payload length when it is, else nil.
local function accepted_override(msg)
    if #msg < BYTE_PAYLOAD - 1 or gcs_sysid == nil then
        return nil
    end
    local msgid = byte_or_zero(msg, BYTE_MSGID) + 256 * byte_or_zero(msg, BYTE_MSGID + 1)
        + 65536 * byte_or_zero(msg, BYTE_MSGID + 2)
    if msgid ~= MSGID_RC_CHANNELS_OVERRIDE then
        return nil
    end
    if byte_or_zero(msg, BYTE_SYSID) ~= gcs_sysid or byte_or_zero(msg, BYTE_COMPID) ~= ROVCTL_COMPID then
        return nil
    end
    return byte_or_zero(msg, BYTE_LEN)
end

-- Pop every queued message; return the newest accepted override (bytes, payload length, receive time).
local function newest_override()
    local best, best_len, best_time = nil, nil, nil
    for _ = 1, QUEUE_DEPTH + 1 do
        local msg, _chan, time_ms = mavlink:receive_chan()
        if msg == nil then
            break
        end
        local len = accepted_override(msg)
        if len ~= nil then
            best, best_len, best_time = msg, len, time_ms
        end
    end
    return best, best_len, best_time
end

local function apply_override(msg, len, hold_ms)
    for k = 1, CHANNELS do
        local chan = output_chan[k]
        if chan ~= nil then
            local pwm = pwm_for(payload_u16(msg, len, 2 * (k - 1)))
            if pwm ~= nil then
                SRV_Channels:set_output_pwm_chan_timeout(chan, pwm, hold_ms)
            end
        end
    end
end

local function step()
    local now = millis()
    if last_refresh == nil or elapsed_ms(now, last_refresh) >= MAP_REFRESH_MS then
        refresh_map()
        last_refresh = now
    end

    local msg, len, time_ms = newest_override()
    local hold_ms = nil
    if msg ~= nil then
        local age_ms = elapsed_ms(now, time_ms)
        if age_ms < 0 then
            age_ms = 0     -- receive stamp a tick ahead of our millis(): treat as fresh
        end
        if age_ms < HOLD_MS then
            hold_ms = HOLD_MS - age_ms
        end                -- else too old: its hold would already have run out
    end
    if hold_ms ~= nil then
        -- Announced armed or not, so a daemon that starts (disarmed) long after boot sees the script alive.
        if last_accept == nil or elapsed_ms(now, last_accept) >= SESSION_GAP_MS then
            gcs:send_text(SEV_INFO, string.format("%srunning, session from %d/%d", TEXT_PREFIX, gcs_sysid,
                ROVCTL_COMPID))
        end
        last_accept = now
    end

    if not arming:is_armed() then
        -- Neutral now, not when the hold runs out; overrides are discarded.
        write_all(NEUTRAL_US, HOLD_MS)
        if was_armed then
            gcs:send_text(SEV_INFO, TEXT_PREFIX .. "disarmed, outputs neutral")
        end
        was_armed = false
        return
    end
    was_armed = true

    if hold_ms ~= nil then
        apply_override(msg, len, hold_ms)
    end
end

local function update()
    local ok, err = pcall(step)
    if not ok then
        report_once("lua_error", SEV_ERROR, "error: " .. tostring(err))
    end
    return update, RUN_PERIOD_MS
end

-- Start-up ---------------------------------------------------------------------------------------------------
-- The receive path first: "running" is sent only once overrides can reach this script. (The receive queue is
-- shared by all scripts: this must be the only running script that pops MAVLink messages.)
mavlink:init(QUEUE_DEPTH, 1)
mavlink:register_rx_msgid(MSGID_RC_CHANNELS_OVERRIDE)
gcs:send_text(SEV_INFO, TEXT_PREFIX .. "running")
for k = 1, CHANNELS do
    SRV_Channels:set_output_scaled(SCRIPT1_FUNCTION + k - 1, 0)
end

return update, RUN_PERIOD_MS
