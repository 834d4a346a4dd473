// The TypeScript client of tests/service/test_generated_clients.py: openapi-fetch over the
// types openapi-typescript generated from /openapi.json (./schema.d.ts, written by the
// test). `tsc --noEmit` checks it (the @ts-expect-error lines must be errors), then
// node runs it against the server given as argv[2] and prints what it got as JSON.
import createClient from "openapi-fetch";
import type { components, operations, paths } from "./schema.js";

type ErrorCode = components["schemas"]["ErrorCode"];
type Same<A, B> = [A] extends [B] ? ([B] extends [A] ? true : false) : false;
const namedOperation: Same<paths["/plan"]["post"], operations["create_plan"]> = true;
const namedFigure: Same<
  paths["/plans/{plan_id}/figure.{fmt}"]["get"],
  operations["get_plan_figure"]
> = true;
const formats: components["schemas"]["FigureFormat"][] = ["png", "svg"];
// @ts-expect-error: a code outside the enum of stable codes
const notACode: ErrorCode = "no_such_code";

const client = createClient<paths>({ baseUrl: process.argv[2] });

const request: components["schemas"]["ChainedFormRequest"] = {
  system: "chained_form",
  start: [0, 0, 0],
  goal: [1, 1, 1],
  duration: 4.0,
  sample_rate: 10.0,
};
const created = await client.POST("/plan", { body: request });
if (created.data === undefined) throw new Error(`POST /plan: ${created.response.status}`);
const plan = created.data;
if (plan.system !== "chained_form") throw new Error("not a chained plan");
const id: string = plan.id;
const samples: number = plan.trajectory.t.length;

const stored = await client.GET("/plans/{plan_id}", { params: { path: { plan_id: id } } });
if (stored.data === undefined) throw new Error(`GET plan: ${stored.response.status}`);

const path = { plan_id: id };
const log = await client.GET("/plans/{plan_id}/log.mcap", {
  params: { path },
  parseAs: "arrayBuffer",
});
if (log.data === undefined) throw new Error(`GET log: ${log.response.status}`);
const part = await client.GET("/plans/{plan_id}/log.mcap", {
  params: { path, header: { range: "bytes=0-7" } },
  parseAs: "arrayBuffer",
});
if (part.data === undefined) throw new Error(`GET log range: ${part.response.status}`);
const figure = await client.GET("/plans/{plan_id}/figure.{fmt}", {
  params: { path: { plan_id: id, fmt: "png" } },
  parseAs: "arrayBuffer",
});
if (figure.data === undefined) throw new Error(`GET figure: ${figure.response.status}`);
const table = await client.GET("/plans/{plan_id}/trajectory.csv", {
  params: { path },
  parseAs: "text",
});
if (table.data === undefined) throw new Error(`GET trajectory.csv: ${table.response.status}`);
const noArm = await client.GET("/plans/{plan_id}/arm.urdf", { params: { path } });
if (noArm.error === undefined) throw new Error("a chained plan had a URDF");
const noArmCode: ErrorCode = noArm.error.code;
// @ts-expect-error: "gif" is no FigureFormat
client.GET("/plans/{plan_id}/figure.{fmt}", { params: { path: { plan_id: id, fmt: "gif" } } });

const refused = await client.POST("/plan", {
  body: { system: "chained_form", start: [0, 0, 0], goal: [1, 1, 1] },
});
if (refused.error === undefined) throw new Error("no duration and no limits was planned");
const code: ErrorCode = refused.error.code;
const argument: string | null | undefined = refused.error.argument;

const health = await client.GET("/healthz");

const head = (data: ArrayBuffer, n: number): number[] => [...new Uint8Array(data, 0, n)];
console.log(
  JSON.stringify({
    checks: [namedOperation, namedFigure, formats.length === 2, notACode.length > 0],
    id,
    samples,
    stored_id: stored.data.id,
    log: { status: log.response.status, size: log.data.byteLength, head: head(log.data, 8) },
    part: { status: part.response.status, size: part.data.byteLength },
    figure: { status: figure.response.status, type: figure.response.headers.get("content-type"), head: head(figure.data, 8) },
    refused: { status: refused.response.status, code, argument },
    trajectory: { status: table.response.status, header: String(table.data).split("\n")[0] },
    no_arm: { status: noArm.response.status, code: noArmCode },
    health: health.data?.status,
  }),
);
