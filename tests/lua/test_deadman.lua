--[[
Tests for config/ardusub/rovctl_deadman.lua under stock Lua 5.4, against tests/lua/mock_ardupilot.lua.

Run from anywhere:  lua5.4 tests/lua/test_deadman.lua     (exit status 1 when a test fails)

Messages are built here as ArduPilot hands them to a script: the C struct mavlink_message_t
(checksum u16, magic, len, incompat, compat, seq, sysid, compid, msgid u24, payload[264], ck[2], signature[13]).
The RC_CHANNELS_OVERRIDE payload is encoded here from the MAVLink definition (fields by size: chan1..8 u16,
target_system, target_component u8, extensions chan9..18 u16), with MAVLink 2's trailing-zero truncation.
Two frames produced by pymavlink 2.4.50 (the reference MAVLink implementation) are embedded as an independent
check of that layout.
]]

local here = (arg and arg[0] or ""):match("^(.*)[/\\]") or "."
package.path = here .. "/?.lua;" .. package.path
local SCRIPT = here .. "/../../config/ardusub/rovctl_deadman.lua"

local mock = require("mock_ardupilot")

-- message building ---------------------------------------------------------------------------------------
local PAYLOAD_SPACE = 264 -- MAVLINK_MAX_PAYLOAD_LEN rounded up to 8-byte words in mavlink_message_t

local function rc_override_payload(chans, opts)
    opts = opts or {}
    local c = {}
    for k = 1, 8 do c[k] = chans[k] or 65535 end
    local p = string.pack("<I2I2I2I2I2I2I2I2BB", c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8],
        opts.target_system or 1, opts.target_component or 1)
    for k = 9, 18 do
        p = p .. string.pack("<I2", chans[k] or 0)
    end
    if not opts.v1 then
        -- MAVLink 2: trailing zero bytes are not sent (at least one byte stays)
        local n = #p
        while n > 1 and p:byte(n) == 0 do n = n - 1 end
        p = p:sub(1, n)
    else
        p = p:sub(1, 18) -- MAVLink 1 has no extensions
    end
    return p
end

-- mavlink_message_t bytes for a payload. opts: sysid, compid, msgid, v1, filler (byte after the payload,
-- default 0xAA so stale buffer contents would show), short (string cut right after the payload).
local function message_struct(payload, opts)
    opts = opts or {}
    local msgid = opts.msgid or 70
    local head = string.pack("<I2BBBBBBB", 0x1234, opts.v1 and 0xFE or 0xFD, #payload, 0, 0, 7,
        opts.sysid or 255, opts.compid or 191)
        .. string.pack("<I3", msgid)
    local body = payload
    if not opts.short then
        body = payload .. string.rep(string.char(opts.filler or 0xAA), PAYLOAD_SPACE - #payload)
            .. string.rep("\0", 2 + 13)
    end
    return head .. body
end

local function override(chans, opts)
    return message_struct(rc_override_payload(chans, opts), opts)
end

-- A MAVLink 2 wire frame (magic .. crc) turned into the struct layout ArduPilot's parser fills in.
local function struct_from_wire_hex(hex)
    local wire = hex:gsub("%x%x", function(h) return string.char(tonumber(h, 16)) end)
    local len = wire:byte(2)
    local header = wire:sub(1, 10)              -- magic len incompat compat seq sysid compid msgid[3]
    local payload = wire:sub(11, 10 + len)
    local crc = wire:sub(11 + len, 12 + len)
    return string.pack("<I2", string.unpack("<I2", crc)) .. header .. payload
        .. string.rep("\0", PAYLOAD_SPACE - len) .. string.rep("\0", 15)
end

-- pymavlink 2.4.50, MAVLink 2, srcSystem 255, srcComponent 191:
--   RC_CHANNELS_OVERRIDE(target 1/1, chan1..8 = 1600, 1400, 65535, 0, 1500, 1500, 1950, 1000)
local PYMAVLINK_FULL = "fd12000000ffbf46000040067805ffff0000dc05dc059e07e80301019d4f"
--   RC_CHANNELS_OVERRIDE(target 0/0, chan1..8 = 1700, 1300, 1500, 1500, 1500, 1500, 0, 0): len 12, truncated
local PYMAVLINK_TRUNCATED = "fd0c000000ffbf460000a4061405dc05dc05dc05dc05bb27"

-- harness ------------------------------------------------------------------------------------------------
local tests = {}
local function test(name, fn) tests[#tests + 1] = { name = name, fn = fn } end

local function fail(msg) error(msg, 3) end
local function eq(actual, expected, what)
    if actual ~= expected then
        fail(string.format("%s: expected %s, got %s", what or "value", tostring(expected), tostring(actual)))
    end
end
local function truthy(v, what) if not v then fail((what or "condition") .. " is false") end end

-- A vehicle with Script1..8 on outputs 1..8, armed, after the script's first run.
local function start(opts)
    opts = opts or {}
    local sim = mock.install()
    if opts.params then sim.params = opts.params end
    local map = opts.map or { 0, 1, 2, 3, 4, 5, 6, 7 }
    for k = 1, 8 do
        if map[k] then sim.functions[map[k]] = 93 + k end
    end
    sim.now_ms = opts.start_ms or 10000
    sim.armed = opts.armed ~= false
    sim.load(SCRIPT)
    sim.run_once()
    return sim
end

-- writes since the last clear, keyed by chan0 (the last write per output)
local function writes_by_chan(sim)
    local out = {}
    for _, w in ipairs(sim.pwm_writes) do out[w.chan] = w end
    return out
end

local function count(t) local n = 0 for _ in pairs(t) do n = n + 1 end return n end

local function texts_with(sim, needle)
    local n = 0
    for _, t in ipairs(sim.texts) do
        if t.text:find(needle, 1, true) then n = n + 1 end
    end
    return n
end

-- Time of the script's next run.
local function next_run(sim) return math.max(sim.now_ms, sim.next_at_ms) end

-- Deliver one message just before the script's next run (receive time = that run, unless opts.received_ms
-- says otherwise), then run the script once.
local function send_and_run(sim, bytes, opts)
    sim.now_ms = next_run(sim)
    truthy(sim.deliver(bytes, opts), "message queued")
    sim.clear_records()
    sim.run_once()
end

-- tests --------------------------------------------------------------------------------------------------
test("start-up: first text, receive registration, scaled outputs", function()
    local sim = mock.install()
    sim.load(SCRIPT)
    truthy(#sim.texts >= 1, "a start-up text")
    eq(sim.texts[1].text, "rovctl deadman: running", "first STATUSTEXT")
    truthy(sim.queue_size and sim.queue_size >= 1, "mavlink:init called with a queue")
    truthy(sim.rx_ids[70], "RC_CHANNELS_OVERRIDE registered")
    for func = 94, 101 do
        truthy(sim.scaled_set[func], "set_output_scaled(" .. func .. ", 0)")
    end
    for _, w in ipairs(sim.scaled_writes) do eq(w.value, 0, "scaled value") end
end)

test("idle Script outputs emit trim (1500), not 0, once the script runs", function()
    local sim = start({ armed = false })
    sim.run_until(sim.now_ms + 100)
    for c = 0, 7 do eq(sim.output_us(c), 1500, "output " .. (c + 1)) end
end)

test("fresh override applied to Script k with a 250 ms hold, then reverts", function()
    local sim = start()
    local chans = { 1600, 1400, 1550, 1450, 1700, 1300, 1520, 1480 }
    local t0 = next_run(sim)
    send_and_run(sim, override(chans))
    local w = writes_by_chan(sim)
    eq(count(w), 8, "outputs written")
    for k = 1, 8 do
        eq(w[k - 1].pwm, chans[k], "pwm of output " .. k)
        eq(w[k - 1].timeout, 250, "hold of output " .. k)
    end
    -- no more messages: outputs hold for 250 ms after receipt, then ArduPilot reverts them to trim
    sim.now_ms = t0 + 249
    eq(sim.output_us(0), 1600, "output 1 just before the hold ends")
    sim.run_until(t0 + 251)
    for c = 0, 7 do eq(sim.output_us(c), 1500, "output " .. (c + 1) .. " after the hold") end
end)

test("channel k goes to the output whose function is Script k, wherever it is", function()
    -- Script1 on output 9, Script2 on output 3, Script3..8 on outputs 1, 2, 4, 5, 6, 7
    local sim = start({ map = { 8, 2, 0, 1, 3, 4, 5, 6 } })
    sim.now_ms = sim.now_ms + 10
    send_and_run(sim, override({ 1601, 1602, 1603, 1604, 1605, 1606, 1607, 1608 }))
    local w = writes_by_chan(sim)
    eq(w[8].pwm, 1601, "Script1 on output 9")
    eq(w[2].pwm, 1602, "Script2 on output 3")
    eq(w[0].pwm, 1603, "Script3 on output 1")
    eq(w[6].pwm, 1608, "Script8 on output 7")
    eq(w[7], nil, "output 8 has no Script function: untouched")
end)

test("a missing Script output is skipped, the others still driven", function()
    local sim = start({ map = { 0, 1, 2, nil, 4, 5, 6, 7 } })
    sim.now_ms = sim.now_ms + 10
    send_and_run(sim, override({ 1600, 1600, 1600, 1600, 1600, 1600, 1600, 1600 }))
    eq(count(writes_by_chan(sim)), 7, "outputs written")
end)

test("other senders are ignored: wrong system id, wrong component id", function()
    local sim = start()
    local chans = { 1700, 1700, 1700, 1700, 1700, 1700, 1700, 1700 }
    sim.now_ms = sim.now_ms + 10
    send_and_run(sim, override(chans, { sysid = 1 }))
    eq(#sim.pwm_writes, 0, "writes for sysid 1")
    send_and_run(sim, override(chans, { sysid = 255, compid = 190 }))
    eq(#sim.pwm_writes, 0, "writes for compid 190 (a GCS on the GCS system id)")
    send_and_run(sim, override(chans, { sysid = 254, compid = 191 }))
    eq(#sim.pwm_writes, 0, "writes for sysid 254 with rovctl's compid")
    send_and_run(sim, override(chans))
    eq(count(writes_by_chan(sim)), 8, "writes for 255/191")
end)

test("the newest accepted message wins; a foreign one after it does not", function()
    local sim = start()
    sim.now_ms = sim.now_ms + 10
    sim.deliver(override({ 1600, 1600, 1600, 1600, 1600, 1600, 1600, 1600 }))
    sim.deliver(override({ 1650, 1650, 1650, 1650, 1650, 1650, 1650, 1650 }))
    sim.deliver(override({ 1900, 1900, 1900, 1900, 1900, 1900, 1900, 1900 }, { sysid = 1 }))
    sim.clear_records()
    sim.run_once()
    eq(writes_by_chan(sim)[0].pwm, 1650, "output 1")
    eq(#sim.queue, 0, "queue drained")
end)

test("messages other than RC_CHANNELS_OVERRIDE are ignored", function()
    local sim = start()
    sim.now_ms = sim.now_ms + 10
    local bytes = override({ 1700, 1700, 1700, 1700, 1700, 1700, 1700, 1700 }, { msgid = 69 })
    send_and_run(sim, bytes, { bypass_filter = true })
    eq(#sim.pwm_writes, 0, "writes")
end)

test("disarmed: neutral on every output, overrides discarded", function()
    local sim = start({ armed = false })
    sim.now_ms = sim.now_ms + 10
    send_and_run(sim, override({ 1700, 1300, 1700, 1300, 1700, 1300, 1700, 1300 }))
    local w = writes_by_chan(sim)
    eq(count(w), 8, "outputs written")
    for c = 0, 7 do eq(w[c].pwm, 1500, "output " .. (c + 1)) end
    eq(#sim.queue, 0, "queue drained while disarmed")
end)

test("disarm while holding a command: neutral at the next run, not after the hold", function()
    local sim = start()
    sim.now_ms = sim.now_ms + 10
    send_and_run(sim, override({ 1800, 1800, 1800, 1800, 1800, 1800, 1800, 1800 }))
    eq(sim.output_us(0), 1800, "armed output")
    sim.armed = false
    local t_disarm = sim.now_ms
    sim.run_once()
    for c = 0, 7 do eq(sim.output_us(c), 1500, "output " .. (c + 1) .. " after disarm") end
    truthy(sim.now_ms - t_disarm <= 20, "neutral within one script period")
end)

test("clamped to 1100..1900; implausible values give neutral and one warning", function()
    local sim = start()
    sim.now_ms = sim.now_ms + 10
    send_and_run(sim, override({ 1000, 2000, 1100, 1900, 800, 2200, 700, 3000 }))
    local w = writes_by_chan(sim)
    eq(w[0].pwm, 1100, "1000 clamps to")
    eq(w[1].pwm, 1900, "2000 clamps to")
    eq(w[2].pwm, 1100, "1100 stays")
    eq(w[3].pwm, 1900, "1900 stays")
    eq(w[4].pwm, 1100, "800 clamps to")
    eq(w[5].pwm, 1900, "2200 clamps to")
    eq(w[6].pwm, 1500, "700 (not a pulse width) gives")
    eq(w[7].pwm, 1500, "3000 (not a pulse width) gives")
    eq(texts_with(sim, "implausible"), 1, "implausible warnings")
    send_and_run(sim, override({ 1500, 1500, 1500, 1500, 1500, 1500, 700, 1500 }))
    eq(texts_with(sim, "implausible"), 0, "implausible warning repeated")
end)

test("0 and 65535 mean no command for that channel", function()
    local sim = start()
    sim.now_ms = sim.now_ms + 10
    send_and_run(sim, override({ 1600, 1600, 1600, 1600, 1600, 1600, 1600, 1600 }))
    local t1 = sim.now_ms
    sim.now_ms = t1 + 100
    send_and_run(sim, override({ 0, 65535, 1400, 1400, 0, 65535, 1400, 1400 }))
    local w = writes_by_chan(sim)
    eq(w[0], nil, "output 1 (0) written")
    eq(w[1], nil, "output 2 (65535) written")
    eq(w[4], nil, "output 5 (0) written")
    eq(w[2].pwm, 1400, "output 3")
    -- the skipped outputs keep their earlier hold, which runs out 250 ms after the first message
    eq(sim.output_us(0), 1600, "output 1 still on its earlier hold")
    sim.run_until(t1 + 251)
    eq(sim.output_us(0), 1500, "output 1 after its hold ran out")
    eq(sim.output_us(2), 1400, "output 3 on the newer hold")
end)

test("pymavlink frame: layout of chan1..8 as on the wire", function()
    local sim = start()
    sim.now_ms = sim.now_ms + 10
    send_and_run(sim, struct_from_wire_hex(PYMAVLINK_FULL))
    local w = writes_by_chan(sim)
    eq(w[0].pwm, 1600, "chan1")
    eq(w[1].pwm, 1400, "chan2")
    eq(w[2], nil, "chan3 = 65535")
    eq(w[3], nil, "chan4 = 0")
    eq(w[6].pwm, 1900, "chan7 = 1950 clamped")
    eq(w[7].pwm, 1100, "chan8 = 1000 clamped")
end)

test("truncated MAVLink 2 payload (pymavlink, len 12): missing channels are no command", function()
    local sim = start()
    sim.now_ms = sim.now_ms + 10
    send_and_run(sim, struct_from_wire_hex(PYMAVLINK_TRUNCATED))
    local w = writes_by_chan(sim)
    eq(w[0].pwm, 1700, "chan1")
    eq(w[5].pwm, 1500, "chan6")
    eq(w[6], nil, "chan7 (truncated away)")
    eq(w[7], nil, "chan8 (truncated away)")
end)

test("bytes past the payload length are never read, in a full or a short buffer", function()
    -- chan1..3 given, chan4..8 = 0: MAVLink 2 sends 6 payload bytes; the buffer after them is 0xFF filler
    local chans = { 1601, 1602, 1603, 0, 0, 0, 0, 0 }
    for _, short in ipairs({ false, true }) do
        local sim = start()
        sim.now_ms = sim.now_ms + 10
        local bytes = override(chans, { target_system = 0, target_component = 0, filler = 0xFF, short = short })
        eq(bytes:byte(4), 6, "payload length")
        send_and_run(sim, bytes)
        local w = writes_by_chan(sim)
        eq(count(w), 3, "outputs written (short = " .. tostring(short) .. ")")
        eq(w[2].pwm, 1603, "chan3")
    end
end)

test("payload cut inside a channel: the missing high byte is 0", function()
    -- len 1: chan1's low byte only, e.g. a value of 0x00C8 (200) whose zero high byte was truncated: not a
    -- pulse width, so neutral
    local sim = start()
    sim.now_ms = sim.now_ms + 10
    send_and_run(sim, message_struct(string.char(200), {}))
    local w = writes_by_chan(sim)
    eq(w[0].pwm, 1500, "chan1")
    eq(count(w), 1, "outputs written")
end)

test("MAVLink 1 override is read the same way", function()
    local sim = start()
    sim.now_ms = sim.now_ms + 10
    send_and_run(sim, override({ 1550, 1450, 1550, 1450, 1550, 1450, 1550, 1450 }, { v1 = true }))
    local w = writes_by_chan(sim)
    eq(count(w), 8, "outputs written")
    eq(w[1].pwm, 1450, "chan2")
end)

test("GCS system id: MAV_GCS_SYSID first, SYSID_MYGCS on older firmware, none = ignore all", function()
    local chans = { 1600, 1600, 1600, 1600, 1600, 1600, 1600, 1600 }
    -- older firmware: only SYSID_MYGCS
    local sim = start({ params = { SYSID_MYGCS = 250 } })
    sim.now_ms = sim.now_ms + 10
    send_and_run(sim, override(chans, { sysid = 255 }))
    eq(#sim.pwm_writes, 0, "writes from 255 when SYSID_MYGCS = 250")
    send_and_run(sim, override(chans, { sysid = 250 }))
    eq(count(writes_by_chan(sim)), 8, "writes from 250")
    -- both present: the new name wins
    sim = start({ params = { MAV_GCS_SYSID = 200, SYSID_MYGCS = 250 } })
    sim.now_ms = sim.now_ms + 10
    send_and_run(sim, override(chans, { sysid = 250 }))
    eq(#sim.pwm_writes, 0, "writes from 250 when MAV_GCS_SYSID = 200")
    send_and_run(sim, override(chans, { sysid = 200 }))
    eq(count(writes_by_chan(sim)), 8, "writes from 200")
    -- neither: an error text, and nothing is applied
    sim = start({ params = {} })
    eq(texts_with(sim, "no MAV_GCS_SYSID"), 1, "error text")
    sim.now_ms = sim.now_ms + 10
    send_and_run(sim, override(chans))
    eq(#sim.pwm_writes, 0, "writes without a GCS system id")
end)

test("a changed GCS system id is picked up", function()
    local sim = start()
    sim.params.MAV_GCS_SYSID = 42
    sim.run_until(sim.now_ms + 600)
    sim.now_ms = sim.now_ms + 1
    send_and_run(sim, override({ 1600 }, { sysid = 42 }))
    eq(writes_by_chan(sim)[0].pwm, 1600, "output 1 after the change")
end)

test("stale messages: the hold counts from receipt, older than 250 ms is dropped", function()
    local sim = start()
    sim.now_ms = sim.now_ms + 10
    send_and_run(sim, override({ 1600 }), { received_ms = next_run(sim) - 100 })
    local w = writes_by_chan(sim)
    eq(w[0].pwm, 1600, "output 1")
    eq(w[0].timeout, 150, "remaining hold of a 100 ms old message")
    send_and_run(sim, override({ 1700 }), { received_ms = next_run(sim) - 250 })
    eq(#sim.pwm_writes, 0, "writes for a message 250 ms old")
end)

test("a daemon that sets Script functions after the script started is picked up", function()
    -- autopilot boots with motor functions 33..40; rovctl later sets 94..101 and sends overrides
    local sim = mock.install()
    for c = 0, 7 do sim.functions[c] = 33 + c end
    sim.armed = true
    sim.now_ms = 5000
    sim.load(SCRIPT)
    sim.run_once()
    sim.deliver(override({ 1600 }))
    sim.clear_records()
    sim.run_once()
    eq(#sim.pwm_writes, 0, "writes while outputs are motors")
    for c = 0, 7 do sim.functions[c] = 94 + c end
    sim.scaled_set = {}
    sim.clear_records()
    sim.run_until(sim.now_ms + 510)
    for c = 0, 7 do eq(sim.output_us(c), 1500, "output " .. (c + 1) .. " idles at trim") end
    eq(texts_with(sim, "Script1..8 on outputs 1,2,3,4,5,6,7,8, sender 255/191"), 1, "map report")
    send_and_run(sim, override({ 1600 }))
    eq(writes_by_chan(sim)[0].pwm, 1600, "output 1")
end)

test("a new session re-announces 'running'", function()
    local sim = start()
    sim.now_ms = sim.now_ms + 10
    send_and_run(sim, override({ 1600 }))
    eq(texts_with(sim, "rovctl deadman: running"), 1, "announcement for the first session")
    sim.now_ms = sim.now_ms + 50
    send_and_run(sim, override({ 1600 }))
    eq(texts_with(sim, "rovctl deadman: running"), 0, "announcement inside a session")
    sim.run_until(sim.now_ms + 1500)
    sim.now_ms = sim.now_ms + 1
    send_and_run(sim, override({ 1600 }))
    eq(texts_with(sim, "rovctl deadman: running"), 1, "announcement after a 1.5 s gap")
end)

test("a session is announced while disarmed too (a daemon checking the script at its start-up)", function()
    local sim = start({ armed = false })
    sim.now_ms = sim.now_ms + 10
    send_and_run(sim, override({ 1500, 1500, 1500, 1500, 1500, 1500, 1500, 1500 }))
    eq(texts_with(sim, "rovctl deadman: running, session from 255/191"), 1, "announcement")
    eq(writes_by_chan(sim)[0].pwm, 1500, "output 1 neutral")
    send_and_run(sim, override({ 1500 }, { compid = 190 }))
    sim.run_until(sim.now_ms + 1500)
    sim.clear_records()
    send_and_run(sim, override({ 1500 }, { compid = 190 }))
    eq(texts_with(sim, "session"), 0, "announcement for another component")
end)

test("a Lua error in the loop is reported once and the loop keeps running", function()
    local sim = start()
    sim.now_ms = sim.now_ms + 10
    sim.fail_next_pwm_write = "simulated binding failure"
    send_and_run(sim, override({ 1600, 1600 }))
    eq(texts_with(sim, "rovctl deadman: error"), 1, "error text")
    truthy(texts_with(sim, "simulated binding failure") == 1, "error text names the error")
    sim.fail_next_pwm_write = "again"
    send_and_run(sim, override({ 1600, 1600 }))
    eq(texts_with(sim, "rovctl deadman: error"), 0, "error text repeated")
    send_and_run(sim, override({ 1650, 1650 }))
    eq(writes_by_chan(sim)[1].pwm, 1650, "output 2 after the errors")
end)

test("millis() wrapping at 2^32 does not stall or stretch the hold", function()
    local sim = start({ start_ms = 4294967296 - 30 })
    sim.run_until(4294967296 - 5)
    send_and_run(sim, override({ 1600 }))
    eq(writes_by_chan(sim)[0].timeout, 250, "hold just before the wrap")
    sim.run_until(4294967296 + 600)  -- map refresh across the wrap
    truthy(next_run(sim) - 10 >= 4294967296, "receive time after the wrap")
    send_and_run(sim, override({ 1700 }), { received_ms = next_run(sim) - 10 })
    local w = writes_by_chan(sim)
    eq(w[0].pwm, 1700, "output 1 after the wrap")
    eq(w[0].timeout, 240, "hold after the wrap")
end)

test("runs every 10..20 ms", function()
    local sim = start()
    local d = sim.run_once()
    truthy(d >= 10 and d <= 20, "period " .. d .. " ms")
end)

-- run ----------------------------------------------------------------------------------------------------
local failed = 0
for _, t in ipairs(tests) do
    local ok, err = pcall(t.fn)
    if ok then
        print("ok   " .. t.name)
    else
        failed = failed + 1
        print("FAIL " .. t.name .. "\n     " .. tostring(err))
    end
end
print(string.format("%d tests, %d failed", #tests, failed))
os.exit(failed == 0 and 0 or 1)
