// The server's HTTP API and telemetry socket, with the token kept for the session.

const TOKEN_KEY = "ispace-token";

/** The token: from the URL fragment (#token=...) once, then from sessionStorage. */
export function takeToken() {
  const params = new URLSearchParams(location.hash.slice(1));
  const fromUrl = params.get("token");
  if (fromUrl) {
    sessionStorage.setItem(TOKEN_KEY, fromUrl);
    // Keep the token out of the address bar (and out of bookmarks and screenshots).
    history.replaceState(null, "", location.pathname + location.search);
  }
  return sessionStorage.getItem(TOKEN_KEY);
}

export function saveToken(token) {
  sessionStorage.setItem(TOKEN_KEY, token);
}

export function forgetToken() {
  sessionStorage.removeItem(TOKEN_KEY);
}

export class ApiError extends Error {
  constructor(status, code, detail) {
    super(detail);
    this.status = status;
    this.code = code;
  }
}

export class Api {
  constructor(token) {
    this.token = token;
  }

  /** fetch() with the token: every route under /api needs it. */
  async send(method, path, { headers = {}, body } = {}) {
    try {
      return await fetch(path, {
        method,
        headers: { ...headers, Authorization: `Bearer ${this.token}` },
        body,
      });
    } catch (err) {
      throw new ApiError(0, "network", `cannot reach the server (${err.message})`);
    }
  }

  async request(method, path, { json, body, contentType } = {}) {
    const headers = {};
    if (json !== undefined) {
      headers["Content-Type"] = "application/json";
      body = JSON.stringify(json);
    } else if (contentType) {
      headers["Content-Type"] = contentType;
    }
    const response = await this.send(method, path, { headers, body });
    const text = await response.text();
    let data = null;
    try {
      data = text ? JSON.parse(text) : null;
    } catch {
      data = { detail: text };
    }
    if (!response.ok) throw refusal(response, data);
    return data;
  }

  get(path) {
    return this.request("GET", path);
  }

  /**
   * An image from /api as a Blob. An <img src> cannot send the token, so images are
   * fetched with it and shown from blob: URLs (URL.createObjectURL).
   */
  async image(path) {
    const response = await this.send("GET", path);
    if (!response.ok) {
      let data = null;
      try {
        data = await response.json();
      } catch {
        // not the usual JSON error body: the status text says enough
      }
      throw refusal(response, data);
    }
    return response.blob();
  }

  setGoal(ugv, x, y) {
    return this.request("POST", `/api/ugvs/${encodeURIComponent(ugv)}/goal`, { json: { x, y } });
  }

  stop(ugv) {
    return this.request("DELETE", `/api/ugvs/${encodeURIComponent(ugv)}/goal`);
  }

  upload(file) {
    return this.request("PUT", "/api/workspace", { body: file, contentType: file.type });
  }
}

/** The server's error body ({error, detail}) as an ApiError. */
function refusal(response, data) {
  const detail = data && typeof data.detail === "string" ? data.detail : response.statusText;
  return new ApiError(response.status, data && data.error, detail);
}

const POLICY_VIOLATION = 1008;
// The server's close code for a token it refuses (an older server said 1008).
const TOKEN_REFUSED = 4401;

/**
 * The telemetry socket: JSON status messages and binary JPEG frames. Reconnects with
 * backoff; a refused token (close 1008) is reported once and not retried.
 */
export class Telemetry {
  constructor(token, { onStatus, onFrame, onOpen, onClose, onRefused }) {
    this.token = token;
    this.handlers = { onStatus, onFrame, onOpen, onClose, onRefused };
    this.backoff = 250;
    this.stopped = false;
    this.connect();
  }

  connect() {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const url = `${scheme}://${location.host}/ws/telemetry?token=${encodeURIComponent(this.token)}`;
    const ws = new WebSocket(url);
    ws.binaryType = "blob";
    this.ws = ws;
    ws.onopen = () => {
      this.backoff = 250;
      this.handlers.onOpen();
    };
    ws.onmessage = (event) => {
      if (typeof event.data === "string") {
        this.handlers.onStatus(JSON.parse(event.data));
      } else {
        this.handlers.onFrame(event.data);
      }
    };
    ws.onclose = (event) => {
      this.handlers.onClose();
      if (this.stopped) return;
      if (event.code === TOKEN_REFUSED || event.code === POLICY_VIOLATION) {
        this.handlers.onRefused(event.reason || "the server refused the token");
        return;
      }
      setTimeout(() => this.connect(), this.backoff);
      this.backoff = Math.min(this.backoff * 2, 4000);
    };
  }

  close() {
    this.stopped = true;
    this.ws.close();
  }
}
