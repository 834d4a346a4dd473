-- wrk script: distinct chained-form POST /plan bodies, responses counted by status.
--
--   wrk -t1 -c8 -d10s -s benchmarks/wrk_distinct.lua http://127.0.0.1:PORT/plan -- BASE
--
-- Request k of thread t (t = 1, 2, ...) has the goal's xi3 = 1 + (BASE + t * 1e7 + k) * 1e-9,
-- as benchmarks/service_load.py's DistinctBodies does: every body differs from every other
-- (threads never repeat one another's, up to 1e7 requests per thread), so no response is
-- served from the plan store. BASE (default 0) keeps a run apart from earlier ones on the
-- same server. response() counts statuses, and 200s whose body reports a validation that
-- passed; done() prints one line for benchmarks/capacity.py to parse:
--
--   HOLOPLAN-WRK {"statuses":{"200":n,...},"validated":n,"requests":n,"errors":n,...}

local threads = {}
local next_id = 1

function setup(thread)
  thread:set("id", next_id)
  next_id = next_id + 1
  table.insert(threads, thread)
end

function init(args)
  local base = tonumber(args[1] or "0") or 0
  offset = base + id * 10000000
  k = 0
  counts = {}
  validated = 0
  path = wrk.path
  headers = { ["Content-Type"] = "application/json" }
end

function request()
  k = k + 1
  local xi3 = string.format("%.17g", 1 + (offset + k) * 1e-9)
  local body = '{"system":"chained_form","start":[0,0,0],"goal":[1,1,' .. xi3
    .. '],"duration":4.0}'
  return wrk.format("POST", path, headers, body)
end

function response(status, headers, body)
  counts[status] = (counts[status] or 0) + 1
  if status == 200 and string.find(body, '"passed":true', 1, true) then
    validated = validated + 1
  end
end

function done(summary, latency, requests)
  local statuses = {}
  local total_validated = 0
  local sent = 0
  for _, thread in ipairs(threads) do
    local c = thread:get("counts") or {}
    for status, n in pairs(c) do
      statuses[status] = (statuses[status] or 0) + n
    end
    total_validated = total_validated + (thread:get("validated") or 0)
    sent = sent + (thread:get("k") or 0)
  end
  local parts = {}
  for status, n in pairs(statuses) do
    table.insert(parts, string.format('"%d":%d', status, n))
  end
  local e = summary.errors
  io.write(string.format(
    'HOLOPLAN-WRK {"statuses":{%s},"validated":%d,"sent":%d,"requests":%d,'
      .. '"duration_us":%d,"errors":{"connect":%d,"read":%d,"write":%d,"status":%d,'
      .. '"timeout":%d},"latency_us":{"p50":%d,"p99":%d,"max":%d,"mean":%.1f}}\n',
    table.concat(parts, ","), total_validated, sent, summary.requests, summary.duration,
    e.connect, e.read, e.write, e.status, e.timeout,
    latency:percentile(50), latency:percentile(99), latency.max, latency.mean))
end
