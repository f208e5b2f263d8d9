--[[
A small stand-in for the ArduPilot scripting bindings that config/ardusub/rovctl_deadman.lua uses, for
running it under a stock Lua 5.4 interpreter.

It models what the script relies on, as ArduPilot documents and implements it:
  * millis() and mavlink receive timestamps are uint32 userdata: arithmetic wraps at 2^32, :toint() gives a
    32-bit signed integer (ArduPilot's Lua has 32-bit integers).
  * mavlink:init(queue_size, num_msgids) (both 0..25), register_rx_msgid(id), receive_chan() returning the
    raw mavlink_message_t bytes, the channel and the receive time; only registered ids are queued, and a full
    queue drops new messages.
  * SRV_Channels:find_channel(func) gives the lowest 0-based output with that function or nil;
    set_output_pwm_chan_timeout(chan, pwm, timeout_ms) holds pwm on that output until the timeout, after
    which the output returns to its function's value (a Script output: SERVOn_TRIM once
    set_output_scaled(func, 0) was called for it, otherwise no pulse = 0).
  * Arguments are type- and range-checked like the C bindings (integers, uint8/uint16 ranges), so a float or
    out-of-range value passed by the script fails the test instead of being silently accepted.

Usage: local sim = require("mock_ardupilot").install()  -- fresh globals and a fresh simulator state.
]]

local M = {}

local U32_MOD = 4294967296

-- uint32 userdata ------------------------------------------------------------------------------------------
local U32 = {}
U32.__index = U32

local function u32(v)
    return setmetatable({ v = math.tointeger(v) % U32_MOD }, U32)
end

local function u32_value(x)
    if getmetatable(x) == U32 then
        return x.v
    end
    assert(math.type(x) == "integer", "uint32 arithmetic with a non-integer")
    return x % U32_MOD
end

U32.__sub = function(a, b) return u32(u32_value(a) - u32_value(b)) end
U32.__add = function(a, b) return u32(u32_value(a) + u32_value(b)) end
U32.__eq = function(a, b) return u32_value(a) == u32_value(b) end
U32.__lt = function(a, b) return u32_value(a) < u32_value(b) end
U32.__le = function(a, b) return u32_value(a) <= u32_value(b) end
U32.__tostring = function(a) return tostring(a.v) end

function U32:toint()
    local v = self.v
    if v >= U32_MOD // 2 then
        v = v - U32_MOD
    end
    return v
end

M.u32 = u32

-- argument checks ------------------------------------------------------------------------------------------
local function check_int(name, v, lo, hi)
    if math.type(v) ~= "integer" then
        error(string.format("%s: expected an integer, got %s (%s)", name, tostring(v), math.type(v) or type(v)), 3)
    end
    if v < lo or v > hi then
        error(string.format("%s: %d out of range %d..%d", name, v, lo, hi), 3)
    end
end

local function check_self(name, obj, expected)
    if obj ~= expected then
        error(name .. ": call it with ':' (method syntax)", 3)
    end
end

local NUM_SERVO_CHANNELS = 32
local SCRIPT1, SCRIPT16 = 94, 109

function M.install()
    local sim = {
        now_ms = 0,               -- simulated AP_HAL::millis()
        armed = false,
        params = { MAV_GCS_SYSID = 255 },
        functions = {},           -- functions[chan0] = SERVOn_FUNCTION
        trim_us = {},             -- trim_us[chan0] = SERVOn_TRIM (default 1500)
        texts = {},               -- { severity, text, at_ms }
        pwm_writes = {},          -- { chan, pwm, timeout, at_ms }
        scaled_writes = {},       -- { func, value, at_ms }
        holds = {},               -- holds[chan0] = { pwm, until_ms }
        scaled_set = {},          -- scaled_set[func] = true once set_output_scaled was called
        queue = {},
        queue_size = nil,
        rx_ids = {},
        rx_capacity = 0,
        fail_next_pwm_write = nil, -- set to an error message to make the next pwm write raise
    }
    for c = 0, NUM_SERVO_CHANNELS - 1 do
        sim.functions[c] = 0
        sim.trim_us[c] = 1500
    end

    -- globals the script sees
    _G.millis = function() return u32(sim.now_ms) end

    local gcs = {}
    function gcs.send_text(self, severity, text)
        check_self("gcs:send_text", self, gcs)
        check_int("gcs:send_text severity", severity, 0, 7)
        assert(type(text) == "string", "gcs:send_text text must be a string")
        sim.texts[#sim.texts + 1] = { severity = severity, text = text, at_ms = sim.now_ms }
    end
    _G.gcs = gcs

    local arming = {}
    function arming.is_armed(self)
        check_self("arming:is_armed", self, arming)
        return sim.armed
    end
    _G.arming = arming

    local param = {}
    function param.get(self, name)
        check_self("param:get", self, param)
        local v = sim.params[name]
        if v == nil then
            return nil
        end
        return v + 0.0        -- ArduPilot returns parameters as floats
    end
    _G.param = param

    local mavlink = {}
    function mavlink.init(self, queue_size, num_msgids)
        check_self("mavlink:init", self, mavlink)
        check_int("mavlink:init queue_size", queue_size, 0, 25)
        check_int("mavlink:init num_msgids", num_msgids, 0, 25)
        if sim.queue_size == nil then
            sim.queue_size = queue_size
            sim.rx_capacity = num_msgids
        end
    end
    function mavlink.register_rx_msgid(self, id)
        check_self("mavlink:register_rx_msgid", self, mavlink)
        check_int("mavlink:register_rx_msgid id", id, 0, (1 << 24) - 1)
        if sim.rx_ids[id] then
            return false
        end
        local n = 0
        for _ in pairs(sim.rx_ids) do n = n + 1 end
        if n >= sim.rx_capacity then
            error("no registrations free")
        end
        sim.rx_ids[id] = true
        return true
    end
    function mavlink.receive_chan(self)
        check_self("mavlink:receive_chan", self, mavlink)
        if sim.queue_size == nil then
            error("RX not initialized")
        end
        local item = table.remove(sim.queue, 1)
        if item == nil then
            return
        end
        return item.bytes, item.chan, item.time
    end
    _G.mavlink = mavlink

    local srv = {}
    function srv.find_channel(self, func)
        check_self("SRV_Channels:find_channel", self, srv)
        check_int("SRV_Channels:find_channel function", func, 0, 255)
        for c = 0, NUM_SERVO_CHANNELS - 1 do
            if sim.functions[c] == func then
                return c
            end
        end
        return nil
    end
    function srv.set_output_scaled(self, func, value)
        check_self("SRV_Channels:set_output_scaled", self, srv)
        check_int("SRV_Channels:set_output_scaled function", func, 0, 255)
        assert(type(value) == "number", "set_output_scaled value must be a number")
        sim.scaled_writes[#sim.scaled_writes + 1] = { func = func, value = value, at_ms = sim.now_ms }
        sim.scaled_set[func] = true
    end
    function srv.set_output_pwm_chan_timeout(self, chan, pwm, timeout_ms)
        check_self("SRV_Channels:set_output_pwm_chan_timeout", self, srv)
        check_int("set_output_pwm_chan_timeout chan", chan, 0, NUM_SERVO_CHANNELS - 1)
        check_int("set_output_pwm_chan_timeout pwm", pwm, 0, 65535)
        check_int("set_output_pwm_chan_timeout timeout", timeout_ms, 0, 65535)
        if sim.fail_next_pwm_write then
            local msg = sim.fail_next_pwm_write
            sim.fail_next_pwm_write = nil
            error(msg)
        end
        sim.pwm_writes[#sim.pwm_writes + 1] = { chan = chan, pwm = pwm, timeout = timeout_ms, at_ms = sim.now_ms }
        sim.holds[chan] = { pwm = pwm, until_ms = sim.now_ms + timeout_ms }
    end
    _G.SRV_Channels = srv

    -- simulator controls ---------------------------------------------------------------------------------

    -- Queue raw mavlink_message_t bytes as ArduPilot's scripting receive hook would (registered ids only).
    function sim.deliver(bytes, opts)
        opts = opts or {}
        if sim.queue_size == nil then
            return false
        end
        local msgid = (string.byte(bytes, 10) or 0) + 256 * (string.byte(bytes, 11) or 0)
            + 65536 * (string.byte(bytes, 12) or 0)
        if not opts.bypass_filter and not sim.rx_ids[msgid] then
            return false
        end
        if #sim.queue >= sim.queue_size then
            return false
        end
        sim.queue[#sim.queue + 1] = {
            bytes = bytes,
            chan = opts.chan or 0,
            time = u32(opts.received_ms or sim.now_ms),
        }
        return true
    end

    -- What output chan0 emits now, as ArduPilot's output loop computes it.
    function sim.output_us(chan)
        local hold = sim.holds[chan]
        if hold and sim.now_ms < hold.until_ms then
            return hold.pwm
        end
        local func = sim.functions[chan]
        if func >= SCRIPT1 and func <= SCRIPT16 then
            if sim.scaled_set[func] then
                return sim.trim_us[chan]
            end
            return 0
        end
        return nil -- not modelled
    end

    function sim.clear_records()
        sim.pwm_writes = {}
        sim.texts = {}
        sim.scaled_writes = {}
    end

    -- Load and start a script the way AP_Scripting does: run its chunk, then call the returned function
    -- after the returned delay, again and again.
    function sim.load(path)
        local chunk, err = loadfile(path, "t")
        if not chunk then
            error(err)
        end
        local fn, delay = chunk()
        assert(type(fn) == "function", "script must return its update function")
        check_int("script start delay", delay, 0, 100000)
        sim.next_fn = fn
        sim.next_at_ms = sim.now_ms + delay
        return fn, delay
    end

    -- Advance simulated time to the script's next run and run it once; returns the delay it asked for.
    function sim.run_once()
        sim.now_ms = math.max(sim.now_ms, sim.next_at_ms)
        local fn, delay = sim.next_fn()
        assert(type(fn) == "function", "update must return a function")
        check_int("update delay", delay, 1, 100000)
        sim.next_fn = fn
        sim.next_at_ms = sim.now_ms + delay
        return delay
    end

    -- Run the script until simulated time reaches `t_ms` (every run whose start is <= t_ms).
    function sim.run_until(t_ms)
        while sim.next_at_ms <= t_ms do
            sim.run_once()
        end
        sim.now_ms = math.max(sim.now_ms, t_ms)
    end

    return sim
end

return M
