// biteask: what the person's page does in the browser. Plain ES2020, no build step.
//
// The page works without it (real buttons in real forms); this adds what a person
// with little hand use needs: number keys, Escape for STOP, switch scanning (auto and
// step), repeat suppression against tremor, speech, the heartbeat that keeps the robot
// allowed to move, and the "Reconnecting…" notice. Settings and URLs come from the
// JSON in <script id="config">, so no inline script is needed (CSP script-src 'self').
(() => {
  "use strict";

  const configElement = document.getElementById("config");
  if (!configElement) return;
  const config = JSON.parse(configElement.textContent);
  const repeatMs = Number(config.repeat_ms) || 0;
  const dwellMs = Math.max(100, Number(config.dwell_s) * 1000 || 2500);
  // After STOP no press but STOP is taken for this long (the person's setting; the server
  // refuses answers within it too). Never less than a second, whatever the config says.
  const guardMs = Math.max(1000, Number(config.stop_guard_s) * 1000 || 3000);
  // A button drawn where another one was takes no press for this long: for a second after
  // a safety screen (data-safety: the robot moving, or stopped) has gone, the buttons of the
  // screens that follow it take no press (a tap aimed at STOP must not land on "Did I get
  // it?" or "Try again", nor one aimed at Back on the next question).
  const settleMs = 1000;
  // The countdown of the guard window is said at its start, whenever a multiple of 5 s is
  // left (10 and 5 of a 12 s window) and at its end: not every second, nor every tick.
  const sayAtSeconds = (left) => left > 0 && left % 5 === 0;

  const state = {
    signature: "", // kind|version|question of the screen shown
    element: null, // the <main id="screen"> that signature was read from
    lastPress: -Infinity, // when the last press was accepted (performance.now())
    synthetic: false, // true while this script clicks a button itself
    answered: false, // one answer per screen: a second press waits for the next one
    streamFresh: false, // true from a (re)connect of the stream until its first screen came
    scanIndex: -1,
    scanTimer: 0,
    countdownTimer: 0,
    countdownEnd: 0,
    holdUntil: 0, // no press but STOP is taken before this (performance.now())
    holdTimer: 0,
    holdTick: 0, // the countdown's interval while a note slot shows the seconds left
    holdSaid: -1, // the seconds left last said in #hold-announce (-1: nothing said yet)
    safety: false, // the screen shown is a safety screen (its main's data-safety)
    safetyLeftAt: -Infinity, // when a safety screen last gave way to another (performance.now())
  };

  const screen = () => document.getElementById("screen");
  const scanTargets = () => Array.from(screen()?.querySelectorAll("[data-scan]") ?? []);
  const signatureOf = (el) => [el.dataset.kind, el.dataset.version, el.dataset.question].join("|");

  // ---- presses --------------------------------------------------------------------

  // A press within repeat_ms of the last accepted one is a tremor's double press, and
  // within the guard window after STOP a panicked one: neither is taken.
  // STOP is never refused: a second STOP is harmless, a lost one is not.
  function accept(isStop) {
    const now = performance.now();
    if (!isStop && (now < state.holdUntil || now - state.lastPress < repeatMs)) return false;
    state.lastPress = now;
    return true;
  }

  const held = () => performance.now() < state.holdUntil;

  // Hold every press but STOP for ms from now (or to the later end already set): the
  // buttons look held, scanning waits at the first (non-moving) target, and once the
  // window has passed everything starts again from there.
  function hold(ms) {
    if (!(ms > 0)) return;
    const until = performance.now() + ms;
    if (until <= state.holdUntil) return;
    state.holdUntil = until;
    window.clearTimeout(state.holdTimer);
    state.holdTimer = window.setTimeout(release, ms);
    showHeld(true);
  }

  const secondsLeft = () => Math.max(0, Math.ceil((state.holdUntil - performance.now()) / 1000));

  // The hold's note slot (screen.html): while held, the seconds left (shown on every tick,
  // said at sensible times); after, the other line. Only the slot's text changes, never
  // its size, so nothing under it moves.
  function showHeld(on) {
    const el = screen();
    if (!el) return;
    el.querySelectorAll("button:not(#stop)").forEach((b) => {
      b.classList.toggle("held", on);
      if (on) b.setAttribute("aria-disabled", "true");
      else b.removeAttribute("aria-disabled");
    });
    const slot = el.querySelector(".hold-slot");
    window.clearInterval(state.holdTick);
    state.holdTick = 0;
    if (!slot) return;
    slot.querySelectorAll(".hold-note").forEach((note) => {
      note.hidden = !on;
    });
    slot.querySelectorAll(".hold-over").forEach((note) => {
      note.hidden = on;
    });
    if (on) {
      tickHold();
      state.holdTick = window.setInterval(tickHold, 200);
    } else if (state.holdSaid >= 0) {
      state.holdSaid = -1;
      sayHold(slot.dataset.sayOver || "");
    }
  }

  function tickHold() {
    const slot = screen()?.querySelector(".hold-slot");
    if (!slot) return;
    const left = secondsLeft();
    slot.querySelectorAll(".hold-left").forEach((span) => {
      span.textContent = String(left);
    });
    if (left > 0 && left !== state.holdSaid && (state.holdSaid < 0 || sayAtSeconds(left))) {
      state.holdSaid = left;
      const words = left === 1 ? "1 second" : `${left} seconds`;
      sayHold((slot.dataset.sayWait || "").replace("{n}", words));
    }
  }

  // The countdown's own polite live region (page.html), apart from the screen's #announce,
  // and the page's voice when the person has speech on (queued: the question is not cut).
  function sayHold(text) {
    const region = document.getElementById("hold-announce");
    if (region) region.textContent = text;
    if (config.speech && window.speechSynthesis && text) {
      const utterance = new SpeechSynthesisUtterance(text);
      utterance.lang = document.documentElement.lang || "en";
      window.speechSynthesis.speak(utterance);
    }
  }

  function release() {
    state.holdTimer = 0;
    state.holdUntil = 0;
    showHeld(false);
    startScan();
  }

  function setModality(button, modality) {
    const input = button.form?.querySelector('input[name="modality"]');
    if (input) input.value = modality;
  }

  function cancelSpeech() {
    if (config.speech && window.speechSynthesis) window.speechSynthesis.cancel();
  }

  // Press a button for the person (number key, switch, Escape), saying how it came.
  function press(button, modality) {
    setModality(button, modality);
    state.synthetic = true;
    try {
      button.click();
    } finally {
      state.synthetic = false;
    }
  }

  // Every click on a screen button passes here first: a pointer's, a native
  // Enter/Space on a focused button (detail 0), or one of press()'s.
  function onClick(event) {
    const button = event.target instanceof Element ? event.target.closest("#screen button") : null;
    if (!button) return;
    const isStop = button.id === "stop";
    const refuse = () => {
      event.preventDefault();
      event.stopImmediatePropagation();
    };
    if (!state.synthetic) {
      if (!accept(isStop)) return refuse();
      setModality(button, event.detail === 0 ? "keyboard" : "pointer");
    }
    if (isStop) hold(guardMs);
    if (!isStop) {
      if (state.answered) return refuse();
      state.answered = true;
    }
    stopScan();
    cancelSpeech();
  }

  // ---- keys -----------------------------------------------------------------------

  const isSwitchKey = (key) => key === " " || key === "Enter";
  const switchModality = () => (config.scan === "auto" ? "switch-auto" : "switch-step");

  function onEscape(el) {
    // Where the robot may be moving (in motion, or out of reach), Escape is STOP.
    if (el.dataset.kind === "motion" || el.dataset.kind === "unreachable") {
      const stop = document.getElementById("stop");
      if (stop && accept(true)) press(stop, "keyboard");
      return;
    }
    // On a question, Escape only goes to "Stop now": one more press ends the meal.
    const control = el.querySelector('[data-control="stop"]');
    if (!control) return;
    const index = scanTargets().indexOf(control);
    if (config.scan !== "off" && index >= 0) {
      highlight(index);
      restartDwell();
    } else {
      control.focus();
    }
  }

  function onKeyDown(event) {
    if (event.altKey || event.ctrlKey || event.metaKey) return;
    const el = screen();
    if (!el) return;
    const key = event.key;
    if (key === "Escape") {
      event.preventDefault();
      if (!event.repeat) onEscape(el);
      return;
    }
    if (el.dataset.kind === "motion") {
      // Scanning in motion: STOP is the only target, any switch press is STOP.
      if (config.scan !== "off" && isSwitchKey(key)) {
        event.preventDefault();
        const stop = document.getElementById("stop");
        if (stop && !event.repeat && accept(true)) press(stop, switchModality());
      }
      return;
    }
    if (/^[1-9]$/.test(key)) {
      const choice = el.querySelector(`[data-choice="${key}"]`);
      if (!choice) return;
      event.preventDefault();
      if (!event.repeat && accept(false)) press(choice, "keyboard");
      return;
    }
    if (!isSwitchKey(key)) return;
    if (config.scan === "off") {
      // Native Enter/Space on the focused button; only a held key's repeats are dropped.
      if (event.repeat) event.preventDefault();
      return;
    }
    event.preventDefault();
    if (event.repeat || !accept(false)) return;
    if (config.scan === "step" && key === " ") {
      advance();
      restartDwell();
    } else {
      const target = scanTargets()[state.scanIndex];
      if (target) press(target, switchModality());
    }
  }

  // A button activates on Space's keyup: while scanning, this script decides instead.
  function onKeyUp(event) {
    if (config.scan !== "off" && event.key === " ") event.preventDefault();
  }

  // ---- scanning -------------------------------------------------------------------

  function highlight(index) {
    const targets = scanTargets();
    targets.forEach((t) => {
      t.classList.remove("scan-focus");
      t.removeAttribute("aria-current");
    });
    const target = targets[index];
    if (!target) return;
    state.scanIndex = index;
    target.classList.add("scan-focus");
    target.setAttribute("aria-current", "true");
    target.focus({ preventScroll: true });
    target.scrollIntoView({ block: "nearest" });
  }

  function advance() {
    const count = scanTargets().length;
    if (count > 0) highlight((state.scanIndex + 1) % count);
  }

  function stopScan() {
    window.clearInterval(state.scanTimer);
    state.scanTimer = 0;
  }

  function restartDwell() {
    stopScan();
    // Held after STOP: the highlight stays on the first target until the window has passed.
    if (config.scan === "auto" && scanTargets().length > 1 && !held()) {
      state.scanTimer = window.setInterval(advance, dwellMs);
    }
  }

  function startScan() {
    stopScan();
    state.scanIndex = -1;
    if (config.scan === "off" || scanTargets().length === 0) return;
    highlight(0);
    restartDwell();
  }

  // ---- each new screen ------------------------------------------------------------

  function say(text) {
    const region = document.getElementById("announce");
    if (region) {
      // Emptied first, so a repeated sentence is announced again.
      region.textContent = "";
      window.setTimeout(() => {
        region.textContent = text;
      }, 50);
    }
    if (config.speech && window.speechSynthesis && text) {
      window.speechSynthesis.cancel();
      const utterance = new SpeechSynthesisUtterance(text);
      utterance.lang = document.documentElement.lang || "en";
      window.speechSynthesis.speak(utterance);
    }
  }

  // The page only shows the time left; the server answers when it runs out.
  function startCountdown(el, isNew) {
    window.clearInterval(state.countdownTimer);
    const box = el.querySelector("[data-countdown-s]");
    const left = box?.querySelector(".countdown-left");
    if (!box || !left) return;
    if (isNew || !state.countdownEnd) {
      state.countdownEnd = performance.now() + Number(box.dataset.countdownS) * 1000;
    }
    const tick = () => {
      const seconds = Math.max(0, Math.ceil((state.countdownEnd - performance.now()) / 1000));
      left.textContent = String(seconds);
      if (seconds === 0) window.clearInterval(state.countdownTimer);
    };
    tick();
    state.countdownTimer = window.setInterval(tick, 250);
  }

  function focusFirst(el) {
    const first = el.dataset.kind === "motion" ? document.getElementById("stop") : el.querySelector(".choice");
    first?.focus({ preventScroll: true });
  }

  // Called after every swap (answers, SSE, reconnects); speaks only when the screen is new.
  function onScreen() {
    const el = screen();
    if (!el) return;
    const signature = signatureOf(el);
    const isNew = signature !== state.signature;
    // The same element with the same screen: a later event of the same swap, nothing to do.
    if (!isNew && el === state.element) return;
    state.element = el;
    state.signature = signature;
    state.answered = false;
    if (el.dataset.title) document.title = el.dataset.title;
    if (isNew) state.holdSaid = -1;
    // The screens within settleMs after a safety screen hold their buttons until then.
    if (isNew && state.safety) state.safetyLeftAt = performance.now();
    state.safety = el.dataset.safety === "true";
    if (isNew) hold(state.safetyLeftAt + settleMs - performance.now());
    if (isNew) {
      state.countdownEnd = 0;
      // A new screen starts at its top (the plate, the question), wherever the last one was left.
      window.scrollTo(0, 0);
      say(el.dataset.speak || "");
    }
    // A screen rendered within the window after STOP says what is left of it (a reload too).
    const note = el.querySelector("[data-hold-ms]");
    if (note) hold(Number(note.dataset.holdMs) || 0);
    showHeld(held());
    focusFirst(el);
    startScan();
    startCountdown(el, isNew);
  }

  // ---- the connection -------------------------------------------------------------

  function showConnection(lost) {
    const notice = document.getElementById("connection");
    if (notice) notice.hidden = !lost;
  }

  // The stream sends the current screen on every (re)connect: the same screen is not
  // swapped again, so focus, scanning and the countdown are not reset under the person.
  function onSseMessage(event) {
    const data = event.detail?.data;
    if (typeof data !== "string") return;
    // The first screen of a new stream: only now is the screen shown the server's own
    // (a restarted server may not have asked again yet), so only now is it "connected".
    if (state.streamFresh) {
      state.streamFresh = false;
      showConnection(false);
    }
    const incoming = new DOMParser().parseFromString(data, "text/html").getElementById("screen");
    if (incoming && screen() && signatureOf(incoming) === state.signature) event.preventDefault();
  }

  function screenUrl() {
    return `/s/${encodeURIComponent(config.sid)}/screen`;
  }

  // The press did not take: the person may press again, and scanning goes on.
  function pressFailed() {
    state.answered = false;
    restartDwell();
  }

  function onResponseError(event) {
    pressFailed();
    // 409: the question had changed; fetch the one shown now.
    if (event.detail?.xhr?.status === 409 && window.htmx) {
      window.htmx.ajax("GET", screenUrl(), { target: "#screen", swap: "outerHTML" });
    }
  }

  function heartbeat() {
    fetch(config.heartbeat_url, {
      method: "POST",
      headers: { "X-CSRF-Token": config.csrf },
      credentials: "same-origin",
      cache: "no-store",
    }).catch(() => {
      // A lost heartbeat is the server's signal to stop the robot; nothing to do here.
    });
  }

  // ---- wiring ---------------------------------------------------------------------

  document.addEventListener("click", onClick, true);
  document.addEventListener("keydown", onKeyDown);
  document.addEventListener("keyup", onKeyUp);
  document.body.addEventListener("htmx:afterSettle", onScreen);
  document.body.addEventListener("htmx:sseBeforeMessage", onSseMessage);
  // Open is not yet connected: the screen shown may be the last server's until the new
  // stream's first screen comes (onSseMessage), and a press on it would be refused.
  document.body.addEventListener("htmx:sseOpen", () => {
    state.streamFresh = true;
  });
  document.body.addEventListener("htmx:sseError", () => showConnection(true));
  document.body.addEventListener("htmx:sendError", () => {
    pressFailed();
    showConnection(true);
  });
  document.body.addEventListener("htmx:responseError", onResponseError);
  // An answer that got through proves the server is there again.
  document.body.addEventListener("htmx:afterRequest", (event) => {
    if (event.detail?.successful) showConnection(false);
  });
  // htmx gives a swapped-in element its own attributes when it settles (at once here,
  // base.html sets no settle delay); watching them too keeps this right whatever the delay.
  const live = document.getElementById("live");
  if (live) {
    // Not the subtree's children: the countdown's ticks must not count as a new screen.
    new MutationObserver(onScreen).observe(live, { childList: true });
    new MutationObserver(onScreen).observe(live, {
      subtree: true,
      attributes: true,
      attributeFilter: ["data-kind", "data-version", "data-question"],
    });
  }
  onScreen();
  heartbeat();
  window.setInterval(heartbeat, Number(config.heartbeat_ms) || 1000);
})();
