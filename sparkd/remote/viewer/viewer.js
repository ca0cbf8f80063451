// The SPARK-Remote viewer page: the robot's video, each arm's guard state, wrench and glove
// levels, live latency figures and, for an operator of the simulated bench, a virtual leader.
// A plain ES module with no dependencies: the robot serves it and may have no internet.
//
// The data channels and their messages are those of sparkd/remote/peer_session.py and
// docs/protocol.md ("Remote data channels"); the capture-time stamp in each frame is
// drivers/wire/frame_stamp.py's.

const ARMS = ["left", "right"]; // the binary messages' arm order and mask bits
const HEADER_BYTES = 16;
const LEADER_ARM_BYTES = 64;
const HAPTICS_ARM_BYTES = 30;
const KIND_LEADER = 0x4c; // "L"
const KIND_HAPTICS = 0x48; // "H"
const VERSION = 1;
const FLAG_PEDAL = 1;
const U32 = 2 ** 32;

const STAMP_BITS = 32;
const STAMP_BLOCK = 16; // px; the strip is STAMP_BITS blocks wide and two blocks high
const STAMP_WIDTH = STAMP_BITS * STAMP_BLOCK;
const STAMP_HEIGHT = 2 * STAMP_BLOCK;

const HEARTBEAT_MS = 500;
const LEADER_PERIOD_MS = 4; // 250 Hz asked; the browser clamps timers to 4 ms at best
const SILENT_MS = 2000; // status comes at 2 Hz: this long without an event is a dead link
const GIVE_UP_MS = 3000; // silent this long: the link is taken for lost (aiortc says so only after ~30 s)
const RETRY_MS = 2000; // a lost or refused link is tried again this often, as long as wanted
const FINAL_REFUSALS = [401, 403, 413, 415]; // a bad token or request: trying again cannot help
const MAX_VIEWS = 4; // video sections offered: the robot fills one per camera, in its order
const REFRESH_MS = 100; // the figures on screen; the data behind them is kept at full rate
const CLOCK_SAMPLES = 16;
const FRAME_RECORDS = 4096;
const AGE_WINDOW = 15; // frames in the shown video age (a median: one late frame is noise)
const FORCE_FULL_N = 50;
const TORQUE_FULL_NM = 10;
const WRENCH_AXES = ["Fx", "Fy", "Fz", "Tx", "Ty", "Tz"];
const GLOVE_MOTORS = ["+x", "−x", "+y", "−y", "+z", "−z"];

// ---- messages --------------------------------------------------------------------------

/** One haptics message (robot → peer) from its bytes; throws on anything malformed. */
export function decodeHaptics(buffer) {
  const view = new DataView(buffer);
  if (view.byteLength < HEADER_BYTES) throw new Error(`${view.byteLength} bytes: no header`);
  const [kind, version, mask] = [view.getUint8(0), view.getUint8(1), view.getUint8(2)];
  if (kind !== KIND_HAPTICS || version !== VERSION) throw new Error(`kind ${kind} v${version}`);
  const names = ARMS.filter((_, i) => (mask >> i) & 1);
  if (names.length === 0 || mask >> ARMS.length) throw new Error(`arm mask ${mask}`);
  if (view.byteLength !== HEADER_BYTES + HAPTICS_ARM_BYTES * names.length) {
    throw new Error(`${view.byteLength} bytes for ${names.length} arm(s)`);
  }
  const arms = {};
  names.forEach((name, i) => {
    const at = HEADER_BYTES + i * HAPTICS_ARM_BYTES;
    const levels = Array.from({ length: 6 }, (_, k) => view.getUint8(at + k));
    const wrench = Array.from({ length: 6 }, (_, k) => view.getFloat32(at + 6 + 4 * k, true));
    arms[name] = { levels, wrench };
  });
  return { seq: view.getUint32(4, true), sentUs: Number(view.getBigUint64(8, true)), arms };
}

/** The bytes of one leader message (peer → robot). `arms`: {name: {q: [6 rad], gripper 0…1,
 * pedal, sampleUs}}; `sentUs` and `sampleUs` on this page's clock [µs]. */
export function encodeLeader(seq, sentUs, arms) {
  const names = ARMS.filter((name) => name in arms);
  const buffer = new ArrayBuffer(HEADER_BYTES + LEADER_ARM_BYTES * names.length);
  const view = new DataView(buffer);
  view.setUint8(0, KIND_LEADER);
  view.setUint8(1, VERSION);
  view.setUint8(2, names.reduce((mask, name) => mask | (1 << ARMS.indexOf(name)), 0));
  view.setUint32(4, seq >>> 0, true);
  view.setBigUint64(8, BigInt(Math.round(sentUs)), true);
  names.forEach((name, i) => {
    const at = HEADER_BYTES + i * LEADER_ARM_BYTES;
    const arm = arms[name];
    arm.q.forEach((q, k) => view.setFloat64(at + 8 * k, q, true));
    view.setFloat32(at + 48, arm.gripper, true);
    view.setUint8(at + 52, arm.pedal ? FLAG_PEDAL : 0);
    view.setBigUint64(at + 56, BigInt(Math.round(arm.sampleUs)), true);
  });
  return buffer;
}

const event = (type, fields = {}) => JSON.stringify({ v: 1, type, ...fields });

// ---- time ------------------------------------------------------------------------------

/** The capture stamp in the RGBA pixels of a frame's bottom-left strip (`STAMP_WIDTH` ×
 * `STAMP_HEIGHT`, row by row), or null when a bit equals its complement (unreadable). */
export function readStamp(pixels) {
  const half = STAMP_BLOCK / 2;
  let value = 0;
  for (let i = 0; i < STAMP_BITS; i++) {
    const x = i * STAMP_BLOCK + half;
    const upper = pixels[(half * STAMP_WIDTH + x) * 4 + 1] > 128; // green as the luma
    const lower = pixels[((STAMP_BLOCK + half) * STAMP_WIDTH + x) * 4 + 1] > 128;
    if (upper === lower) return null;
    value = value * 2 + (upper ? 1 : 0); // not <<: it would go negative at bit 31
  }
  return value;
}

/** `a − b` modulo 2³², as a signed number (µs): a stamp wraps every 71.6 min. */
export function wrapDiff(a, b) {
  const d = (((a - b) % U32) + U32) % U32;
  return d >= U32 / 2 ? d - U32 : d;
}

/** The robot's clock (its `time.monotonic()`, µs) from this page's `performance.now()`,
 * estimated from heartbeat echoes: the offset of the echo with the shortest round trip among
 * the last few is the tightest (its error is at most half that round trip). */
export class RobotClock {
  constructor() {
    this.samples = [];
    this.rttMs = null;
    this.offsetUs = null;
  }

  /** A heartbeat answer: the robot's `robotUs` when it answered our `echoUs`, seen at `nowUs`. */
  echo(robotUs, echoUs, nowUs) {
    const rttUs = nowUs - echoUs;
    if (!(rttUs >= 0)) return;
    this.samples.push({ rttUs, offsetUs: robotUs + rttUs / 2 - nowUs });
    if (this.samples.length > CLOCK_SAMPLES) this.samples.shift();
    this.rttMs = rttUs / 1000;
    this.offsetUs = this.samples.reduce((a, b) => (b.rttUs < a.rttUs ? b : a)).offsetUs;
  }

  /** The robot's time [µs] at this page's `pageMs`, or null before the first echo. */
  robotUs(pageMs) {
    return this.offsetUs === null ? null : pageMs * 1000 + this.offsetUs;
  }
}

const median = (values) => {
  const s = [...values].sort((a, b) => a - b);
  return s.length ? s[Math.floor(s.length / 2)] : null;
};

// ---- the page --------------------------------------------------------------------------

const $ = (id) => document.getElementById(id);
const clone = (id) => $(id).content.firstElementChild.cloneNode(true);

/** One bar of a figure in −full…full (centred) or 0…full. */
class Bar {
  constructor(parent, label, full, unit, centred) {
    this.el = clone("bar");
    this.el.querySelector(".label").textContent = label;
    this.fill = this.el.querySelector(".fill");
    this.value = this.el.querySelector(".value");
    Object.assign(this, { full, unit, centred });
    this.el.classList.toggle("centred", centred);
    parent.append(this.el);
  }

  show(v) {
    const f = Math.max(-1, Math.min(1, v / this.full));
    if (this.centred) {
      this.fill.style.left = `${50 + Math.min(0, f) * 50}%`;
      this.fill.style.width = `${Math.abs(f) * 50}%`;
    } else {
      this.fill.style.left = "0";
      this.fill.style.width = `${Math.max(0, f) * 100}%`;
    }
    this.value.textContent = `${v.toFixed(this.unit === "" ? 0 : 1)} ${this.unit}`;
  }
}

/** An arm's card: guard mode, protective stops, leader age, wrench and glove bars. */
class ArmCard {
  constructor(parent, name) {
    this.el = clone("arm-card");
    this.el.dataset.arm = name;
    this.el.querySelector(".arm-name").textContent = name;
    const wrench = this.el.querySelector(".wrench");
    const glove = this.el.querySelector(".glove");
    this.wrench = WRENCH_AXES.map((axis, k) =>
      k < 3 ? new Bar(wrench, axis, FORCE_FULL_N, "N", true)
        : new Bar(wrench, axis, TORQUE_FULL_NM, "N·m", true));
    this.glove = GLOVE_MOTORS.map((motor) => new Bar(glove, motor, 255, "", false));
    parent.append(this.el);
  }

  showStatus(status) {
    const mode = this.el.querySelector(".mode");
    mode.textContent = status.mode;
    mode.dataset.mode = status.mode;
    this.el.querySelector(".reason").textContent = status.reason;
    this.el.querySelector(".estops").textContent = String(status.estops);
  }

  showHaptics(arm) {
    arm.wrench.forEach((v, k) => this.wrench[k].show(v));
    arm.levels.forEach((v, k) => this.glove[k].show(v));
  }
}

/** One arm of the virtual leader: six joint sliders, the gripper and the pedal. */
class LeaderArm {
  constructor(parent, arm) {
    this.name = arm.name;
    this.q = [...arm.start_q_rad]; // until the first status says where the arm is
    this.placed = false;
    this.moved = false;
    this.gripper = 0;
    this.pedal = false;
    this.el = clone("leader-arm");
    this.el.dataset.arm = arm.name;
    this.el.querySelector("legend").textContent = arm.name;
    const joints = this.el.querySelector(".joints");
    this.sliders = this.q.map((q, k) => {
      const label = document.createElement("label");
      label.className = "slider";
      const input = Object.assign(document.createElement("input"), {
        type: "range", min: arm.q_min_rad[k], max: arm.q_max_rad[k], step: 0.001, value: q,
      });
      input.className = `joint joint-${k}`;
      const out = document.createElement("output");
      out.textContent = q.toFixed(3);
      input.addEventListener("input", () => {
        this.moved = true;
        this.q[k] = Number(input.value);
        out.textContent = this.q[k].toFixed(3);
      });
      label.append(`q${k + 1}`, input, out);
      joints.append(label);
      return input;
    });
    const gripper = this.el.querySelector(".gripper");
    gripper.addEventListener("input", () => {
      this.gripper = Number(gripper.value);
      gripper.nextElementSibling.textContent = this.gripper.toFixed(2);
    });
    this.pedalToggle = this.el.querySelector(".pedal-toggle");
    this.pedalToggle.addEventListener("change", () => {
      this.pedal = this.pedalToggle.checked;
    });
    parent.append(this.el);
  }

  /** Put every slider at `q` [rad] (the arm's pose), unless the operator has moved one. */
  place(q) {
    this.placed = true;
    if (this.moved) return;
    this.q = [...q];
    this.sliders.forEach((input, k) => {
      input.value = q[k];
      input.nextElementSibling.textContent = q[k].toFixed(3);
    });
  }

  release() {
    this.pedal = false;
    this.pedalToggle.checked = false;
  }

  sample(nowUs) {
    return { q: this.q, gripper: this.gripper, pedal: this.pedal, sampleUs: nowUs };
  }
}

/** The page's state and its one connection to the robot. Exposed as `window.sparkViewer` so
 * tests and the browser bench can read the same figures the page shows. */
class Viewer {
  constructor() {
    this.video = $("video");
    this.views = []; // per camera, in the robot's order: {name, stream}
    this.mainView = 0; // the camera shown large; the others are small views below it
    this.canvas = document.createElement("canvas");
    Object.assign(this.canvas, { width: STAMP_WIDTH, height: STAMP_HEIGHT });
    this.strip = this.canvas.getContext("2d", { willReadFrequently: true });
    this.config = null; // GET /viewer/config.json: the virtual leader's arms, may viewers e-stop
    this.pc = null;
    this.channels = null;
    this.timers = [];
    this.wanted = null; // {role, token} while the page should stay connected
    this.retry = undefined; // the pending retry's timer
    this.resetSession();
    this.presented = 0; // rVFC callbacks: frames this page saw presented
    this.unreadable = 0; // presented frames whose stamp could not be read
    this.frames = []; // the newest FRAME_RECORDS presented frames: stamp, times, age
    this.watchFrames();
    setInterval(() => this.refresh(), REFRESH_MS);
  }

  resetSession() {
    this.role = null;
    this.hello = null;
    this.status = null;
    this.cards = {};
    this.leaderArms = {};
    this.leaderSeq = 0;
    this.leaderSent = 0;
    this.leaderSkipped = 0; // sends left out while the channel still held the previous one
    this.haptics = null;
    this.hapticsReceived = 0;
    this.badMessages = 0;
    this.lastEventMs = null;
    this.linkState = "idle";
    this.clock = new RobotClock();
    $("arms").replaceChildren();
    $("leader-arms").replaceChildren();
    $("leader").hidden = true;
    $("estop").hidden = true;
    $("trial").hidden = true;
    this.showTrial(null);
  }

  async loadConfig() {
    const r = await fetch("/viewer/config.json");
    this.config = r.ok ? await r.json() : null;
  }

  /** Connect as `role` ("viewer" or "operator") with the bearer `token` (may be empty), and
   * keep connecting again whenever the link is lost, until `close`. */
  async connect(role, token) {
    this.wanted = { role, token };
    clearTimeout(this.retry);
    return this.dial();
  }

  async dial() {
    const { role, token } = this.wanted;
    this.dropLink();
    this.resetSession();
    this.setLink("connecting", "connecting…");
    const pc = new RTCPeerConnection({ iceServers: [] });
    this.pc = pc;
    for (let i = 0; i < MAX_VIEWS; i++) pc.addTransceiver("video", { direction: "recvonly" });
    this.views = [];
    const fast = { negotiated: true, ordered: false, maxRetransmits: 0 };
    this.channels = {
      leader: pc.createDataChannel("leader", { ...fast, id: 0 }),
      haptics: pc.createDataChannel("haptics", { ...fast, id: 1 }),
      events: pc.createDataChannel("events", { negotiated: true, id: 2 }),
    };
    for (const channel of Object.values(this.channels)) channel.binaryType = "arraybuffer";
    this.channels.haptics.onmessage = (m) => this.onHaptics(m.data);
    this.channels.events.onmessage = (m) => this.onEvent(m.data);
    this.channels.events.onopen = () => this.startTimers();
    pc.ontrack = (e) => this.onTrack(e);
    pc.onconnectionstatechange = () => {
      if (pc !== this.pc) return;
      if (["failed", "closed"].includes(pc.connectionState)) this.lost(pc.connectionState);
    };
    await pc.setLocalDescription(await pc.createOffer());
    await iceGathered(pc); // no trickle ICE: the offer carries every candidate
    const headers = { "Content-Type": "application/json" };
    if (token) headers.Authorization = `Bearer ${token}`;
    const body = JSON.stringify({ sdp: pc.localDescription.sdp, type: "offer", role });
    const r = await fetch("/offer", { method: "POST", headers, body });
    const answer = await r.json().catch(() => ({}));
    if (!r.ok) {
      this.dropLink();
      this.setLink("refused", `refused (${r.status}): ${answer.error ?? r.statusText}`);
      if (FINAL_REFUSALS.includes(r.status)) this.wanted = null;
      else this.scheduleRetry();
      return false;
    }
    // The cameras in the answer's video sections' order (each section's transceiver is ours,
    // in the order added): set before the answer is applied, whose tracks come with it.
    this.views = (answer.cameras ?? []).map((name) => ({ name, stream: null }));
    this.mainView = 0;
    await pc.setRemoteDescription(answer);
    this.role = role;
    this.setLink("connected", `${role}: waiting for the robot`);
    return true;
  }

  /** End the link for good (no retry). */
  close() {
    this.wanted = null;
    clearTimeout(this.retry);
    this.dropLink();
  }

  dropLink() {
    for (const t of this.timers) clearInterval(t);
    this.timers = [];
    if (this.pc !== null) this.pc.close();
    this.pc = null;
    this.channels = null;
  }

  lost(why) {
    this.dropLink();
    // No controls and no stale figures without a link (an e-stop pressed now could not be
    // sent). A new link starts with every pedal up, so an arm engages only on a new press.
    this.resetSession();
    this.setLink("lost", `link ${why}: connecting again`);
    this.scheduleRetry();
  }

  scheduleRetry() {
    if (this.wanted === null) return;
    clearTimeout(this.retry);
    this.retry = setTimeout(() => {
      this.dial().catch((e) => {
        this.setLink("refused", `cannot connect: ${e.message}`);
        this.scheduleRetry();
      });
    }, RETRY_MS);
  }

  setLink(state, text) {
    this.linkState = state;
    const link = $("link");
    link.dataset.state = state;
    link.textContent = text;
  }

  onTrack(e) {
    const receiver = e.receiver;
    if ("jitterBufferTarget" in receiver) receiver.jitterBufferTarget = 0; // newest frame first
    const index = this.pc.getTransceivers().indexOf(e.transceiver);
    if (index < 0 || index >= this.views.length) return; // a section the robot left empty
    this.views[index].stream = new MediaStream([e.track]);
    this.showViews();
  }

  /** Show camera `index` large and the others small; a click on a small one swaps it in. */
  showView(index) {
    if (index < 0 || index >= this.views.length) return;
    this.mainView = index;
    this.showViews();
  }

  showViews() {
    const main = this.views[this.mainView];
    if (main?.stream && this.video.srcObject !== main.stream) {
      this.video.srcObject = main.stream;
      this.video.play().catch(() => {}); // muted autoplay is allowed; a refusal shows as no video
    }
    $("main-view").textContent = main ? main.name : "";
    const small = this.views.flatMap((view, index) => {
      if (index === this.mainView || !view.stream) return [];
      const video = Object.assign(document.createElement("video"), {
        muted: true, autoplay: true, playsInline: true, srcObject: view.stream,
      });
      const figure = document.createElement("figure");
      figure.dataset.camera = view.name;
      figure.title = `show ${view.name} large (V cycles)`;
      figure.append(video, Object.assign(document.createElement("figcaption"), {
        textContent: view.name,
      }));
      figure.addEventListener("click", () => this.showView(index));
      video.play().catch(() => {});
      return [figure];
    });
    $("views").replaceChildren(...small);
  }

  startTimers() {
    const heartbeat = () => this.send(event("heartbeat", { t_us: Math.round(nowUs()) }));
    heartbeat();
    this.timers.push(setInterval(heartbeat, HEARTBEAT_MS));
    this.timers.push(setInterval(() => this.sendLeader(), LEADER_PERIOD_MS));
  }

  /** Send one event; false when the events channel is not open. */
  send(text) {
    const events = this.channels?.events;
    if (events?.readyState !== "open") return false;
    events.send(text);
    return true;
  }

  /** This page may stop the arms: an operator always, a viewer where the robot allows. */
  canStop() {
    return this.hello !== null
      && (this.hello.role === "operator" || this.config?.viewer_estop === true);
  }

  estop() {
    const sent = this.send(event("estop"));
    // The robot holds every arm until its pedal is seen up: release ours so a press re-engages.
    for (const arm of Object.values(this.leaderArms)) arm.release();
    const again = this.role === "operator" ? "release and press a pedal to engage again"
      : "the operator's pedal engages again";
    this.setMessage(sent ? `e-stop sent: ${again}`
      : "e-stop NOT sent: the link is down (the robot stops the arms by itself)");
  }

  /** One leader message with every virtual arm, if this page drives and the channel is idle
   * (unordered, no retransmits: a queued sample would only arrive stale). */
  sendLeader() {
    const leader = this.channels?.leader;
    const arms = Object.values(this.leaderArms);
    if (this.role !== "operator" || !arms.length || leader?.readyState !== "open") return;
    if (leader.bufferedAmount > 0) {
      this.leaderSkipped++;
      return;
    }
    const now = nowUs();
    const samples = Object.fromEntries(arms.map((a) => [a.name, a.sample(now)]));
    this.leaderSeq = (this.leaderSeq + 1) % U32;
    leader.send(encodeLeader(this.leaderSeq, now, samples));
    this.leaderSent++;
  }

  onHaptics(data) {
    try {
      const message = decodeHaptics(data);
      if (this.haptics === null || wrapDiff(message.seq, this.haptics.seq) > 0) {
        this.haptics = message; // unordered: only a newer one replaces what is shown
      }
      this.hapticsReceived++;
    } catch {
      this.badMessages++;
    }
  }

  onEvent(data) {
    let e;
    try {
      e = JSON.parse(data);
    } catch {
      this.badMessages++;
      return;
    }
    this.lastEventMs = performance.now();
    if (e.type === "hello") this.onHello(e);
    else if (e.type === "status") this.onStatus(e);
    else if (e.type === "heartbeat" && e.echo_us !== undefined && e.echo_us !== null) {
      this.clock.echo(e.t_us, e.echo_us, nowUs());
    } else if (e.type === "error") this.setMessage(e.text);
  }

  onStatus(status) {
    this.status = status;
    this.showTrial(status.trial ?? null);
    // The virtual leader starts where each arm is (the arm may have moved since its start
    // pose, and the pedal engages only near it), once per session, before the sliders move.
    for (const [name, arm] of Object.entries(this.leaderArms)) {
      const q = status.arms?.[name]?.q_rad;
      if (q && !arm.placed) arm.place(q);
    }
  }

  onHello(hello) {
    this.hello = hello;
    this.setLink("connected", `${hello.role} · ${hello.mode}`);
    const arms = $("arms");
    arms.replaceChildren();
    this.cards = Object.fromEntries(hello.arms.map((name) => [name, new ArmCard(arms, name)]));
    const operator = hello.role === "operator";
    $("estop").hidden = !this.canStop();
    $("trial").hidden = false; // everyone sees the trial; only the operator runs it
    $("trial-form").hidden = !operator;
    const task = $("trial-task-input");
    if (hello.task && !task.value) task.value = hello.task; // the robot's own task, to start
    if (hello.virtual_leader && operator) this.offerLeader(hello.arms);
  }

  /** The virtual leader's sliders, for the arms the robot has and the config describes. */
  offerLeader(names) {
    const arms = (this.config?.arms ?? []).filter(
      (a) => names.includes(a.name) && ARMS.includes(a.name));
    if (!arms.length) {
      this.setMessage("the robot offers a virtual leader but published no arms for it");
      return;
    }
    const parent = $("leader-arms");
    parent.replaceChildren();
    this.leaderArms = Object.fromEntries(arms.map((a) => [a.name, new LeaderArm(parent, a)]));
    $("leader").hidden = false;
  }

  /** The trial in progress (the robot's `status.trial`), or none. */
  showTrial(trial) {
    const state = trial === null ? "none" : trial.paused ? "paused" : "running";
    $("trial-state").dataset.state = state;
    $("trial-state").textContent = trial === null ? "no trial"
      : trial.paused ? "paused (e-stop)" : "running";
    $("trial-task").textContent = trial?.task ?? "";
    $("trial-time").textContent = trial === null ? "–" : `${trial.time_s.toFixed(1)} s`;
    $("trial-estops").textContent = trial === null ? "" : `e-stops ${trial.estops}`;
  }

  /** Start a trial of the task typed in, or end the one running (`success`, `fail`,
   * `abort`): the operator's only; the robot answers what it cannot do with an error. */
  trial(action) {
    const fields = { action };
    if (action === "start") {
      const task = $("trial-task-input");
      if (!task.reportValidity()) return;
      fields.task = task.value;
      fields.operator = $("trial-operator").value;
    }
    this.request(`trial ${action}`, event("trial", fields), "");
  }

  /** Recover every arm in a protective stop (then a pedal press engages it). */
  recover() {
    this.request("recover", event("recover"), ": release and press a pedal to engage again");
  }

  /** Every arm home, hold-to-run: each moves only while its pedal is held. */
  home() {
    this.request("home", event("home"), ": press and hold a pedal to move that arm home");
  }

  /** Drop the recording's episode being recorded (or else the last one written). */
  discard() {
    this.request("discard", event("discard"), "");
  }

  /** One of the operator's requests (`what`, the event `text`), and whether it went; a
   * viewer's page sends none (the robot would refuse it). */
  request(what, text, hint) {
    if (this.hello?.role !== "operator") return;
    this.setMessage(this.send(text) ? `${what} sent${hint}` : `${what} NOT sent: the link is down`);
  }

  setMessage(text) {
    $("message").textContent = text;
  }

  watchFrames() {
    if (!("requestVideoFrameCallback" in HTMLVideoElement.prototype)) {
      this.setMessage("this browser cannot time frames: no video age");
      return;
    }
    const onFrame = (now, meta) => {
      this.onFrame(now, meta);
      this.video.requestVideoFrameCallback(onFrame);
    };
    this.video.requestVideoFrameCallback(onFrame);
  }

  /** A presented frame: read its capture stamp and record its age on the robot's clock. */
  onFrame(now, meta) {
    this.presented++;
    const { width, height } = meta;
    if (width < STAMP_WIDTH || height < STAMP_HEIGHT) {
      this.unreadable++;
      return;
    }
    this.strip.drawImage(this.video, 0, height - STAMP_HEIGHT, STAMP_WIDTH, STAMP_HEIGHT,
      0, 0, STAMP_WIDTH, STAMP_HEIGHT);
    const stamp = readStamp(this.strip.getImageData(0, 0, STAMP_WIDTH, STAMP_HEIGHT).data);
    if (stamp === null) {
      this.unreadable++;
      return;
    }
    // Presented = when the compositor shows it, not when this callback runs (a little earlier).
    const shownMs = meta.expectedDisplayTime ?? now;
    const robotUs = this.clock.robotUs(shownMs);
    const ageMs = robotUs === null ? null : wrapDiff(robotUs, stamp) / 1000;
    const { presentedFrames } = meta;
    this.frames.push({ stamp, shownMs, presentedFrames, ageMs });
    if (this.frames.length > FRAME_RECORDS) this.frames.shift();
  }

  /** The video's age as shown: the median over the newest frames [ms], or null. */
  videoAgeMs() {
    const ages = this.frames.slice(-AGE_WINDOW).map((f) => f.ageMs).filter((a) => a !== null);
    return median(ages);
  }

  /** Presented frames per second over the newest records, from the player's own count. */
  presentedFps() {
    const recent = this.frames.slice(-60);
    if (recent.length < 2) return null;
    const [a, b] = [recent[0], recent[recent.length - 1]];
    return ((b.presentedFrames - a.presentedFrames) * 1000) / (b.shownMs - a.shownMs);
  }

  refresh() {
    const quiet = this.lastEventMs === null ? 0 : performance.now() - this.lastEventMs;
    const silent = quiet > SILENT_MS;
    if (quiet > GIVE_UP_MS && ["connected", "silent"].includes(this.linkState)) {
      this.lost("silent");
    } else if (silent && this.linkState === "connected") this.setLink("silent", "robot silent");
    else if (!silent && this.linkState === "silent") this.setLink("connected", "connected");
    const age = this.videoAgeMs();
    $("video-age").textContent = age === null ? "–" : `${age.toFixed(0)} ms`;
    // Video older than ~200 ms is flagged: an operator should not steer by it.
    const level = age === null ? "" : age > 200 ? "bad" : age > 100 ? "warn" : "ok";
    $("video-age").dataset.level = level;
    $("rtt").textContent = this.clock.rttMs === null ? "–" : `${this.clock.rttMs.toFixed(1)} ms`;
    const delay = this.status?.leader_delay_ms;
    $("leader-delay").textContent = delay === null || delay === undefined ? "–"
      : `${delay.toFixed(1)} ms`;
    const fps = this.presentedFps();
    $("fps").textContent = fps === null ? "–" : `${fps.toFixed(1)} fps`;
    $("robot-mode").textContent = this.hello ? this.hello.mode : "–";
    for (const [name, card] of Object.entries(this.cards)) {
      const status = this.status?.arms?.[name];
      if (status) card.showStatus(status);
      const haptics = this.haptics?.arms?.[name];
      if (haptics) card.showHaptics(haptics);
    }
  }

  /** What the page shows and counts, as plain data (for tests and the bench). */
  summary() {
    const quality = this.video.getVideoPlaybackQuality();
    return {
      link: this.linkState,
      role: this.hello?.role ?? null,
      hello: this.hello,
      status: this.status,
      haptics: this.haptics,
      hapticsReceived: this.hapticsReceived,
      badMessages: this.badMessages,
      leaderSent: this.leaderSent,
      leaderSkipped: this.leaderSkipped,
      leaderArms: Object.keys(this.leaderArms),
      presented: this.presented,
      unreadable: this.unreadable,
      stamped: this.frames.length,
      videoAgeMs: this.videoAgeMs(),
      presentedFps: this.presentedFps(),
      rttMs: this.clock.rttMs,
      clockKnown: this.clock.offsetUs !== null,
      totalVideoFrames: quality.totalVideoFrames,
      droppedVideoFrames: quality.droppedVideoFrames,
      videoSize: [this.video.videoWidth, this.video.videoHeight],
      views: this.views.map((v) => v.name),
      mainView: this.views[this.mainView]?.name ?? null,
    };
  }
}

/** The operator's keys for the trial panel (besides Esc, the e-stop). */
const TRIAL_KEYS = {
  t: "start", s: "success", f: "fail", a: "abort", r: "recover", h: "home", d: "discard",
};

/** This page's clock [µs]: `performance.now()`, monotonic like the robot's. */
const nowUs = () => performance.now() * 1000;

function iceGathered(pc) {
  if (pc.iceGatheringState === "complete") return Promise.resolve();
  return new Promise((resolve) => {
    pc.addEventListener("icegatheringstatechange", () => {
      if (pc.iceGatheringState === "complete") resolve();
    });
  });
}

function start() {
  const viewer = new Viewer();
  window.sparkViewer = viewer;
  const params = new URLSearchParams(location.hash.slice(1));
  // The token leaves the address bar (and the history) once read: a shared screen or a copied
  // address must not hand it on.
  history.replaceState(null, "", location.pathname + location.search);
  const token = $("token");
  const role = $("role");
  token.value = params.get("token") ?? "";
  if (params.get("role") === "operator") role.value = "operator";
  const connect = () => viewer.connect(role.value, token.value.trim()).catch((e) => {
    viewer.setLink("refused", `cannot connect: ${e.message}`);
  });
  $("connect-form").addEventListener("submit", (e) => {
    e.preventDefault();
    connect();
  });
  $("estop").addEventListener("click", () => viewer.estop());
  $("trial-form").addEventListener("submit", (e) => {
    e.preventDefault();
    viewer.trial("start");
  });
  for (const action of ["success", "fail", "abort"]) {
    $(`trial-${action}`).addEventListener("click", () => viewer.trial(action));
  }
  $("recover").addEventListener("click", () => viewer.recover());
  $("home").addEventListener("click", () => viewer.home());
  $("discard").addEventListener("click", () => viewer.discard());
  document.addEventListener("keydown", (e) => {
    if (e.key === "Escape" && viewer.canStop()) viewer.estop();
    // Letters act only outside the page's fields, so typing a task name never ends a trial.
    if (e.target instanceof HTMLInputElement || e.target instanceof HTMLSelectElement) return;
    if (e.key.toLowerCase() === "v") viewer.showView((viewer.mainView + 1) % viewer.views.length);
    const keyed = TRIAL_KEYS[e.key.toLowerCase()];
    if (keyed === "recover") viewer.recover();
    else if (keyed === "home") viewer.home();
    else if (keyed === "discard") viewer.discard();
    else if (keyed) viewer.trial(keyed);
  });
  window.addEventListener("pagehide", () => viewer.close());
  // Watching needs no choice: connect as soon as the page knows the robot's arms.
  viewer.loadConfig().catch(() => {}).then(connect);
}

if (document.getElementById("video")) start();
