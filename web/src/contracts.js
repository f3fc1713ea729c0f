// What the client knows of the service's contracts (solver/contracts.py, the
// job statuses), taken from GET /api/v1/info instead of guessed: every job
// status and the terminal ones, the input file formats, the asset names.

/** A name pattern of /info's assets ("frames/{k}.glb": k a frame index from 0) as a RegExp. */
function templateRegExp(template) {
  const parts = template.split("{k}").map((s) => s.replace(/[.*+?^${}()|[\]\\]/g, "\\$&"));
  return new RegExp(`^${parts.join("(\\d+)")}$`);
}

/** The facts of one /info body. info may be null (the service did not answer): then
 * no status is known to be terminal, every file is let through (the server's
 * answer names what it refuses), and assets are labelled by their names. */
export function contractsOf(info) {
  const terminal = new Set(info?.terminal_statuses ?? []);
  const frameFormats = info?.frame_formats ?? [];
  const sequenceFormats = info?.sequence_formats ?? [];
  const inputFormats = [...frameFormats, ...sequenceFormats].map((e) => e.toLowerCase());
  // [name or template, description, RegExp or null], in /info's order (the downloads' order).
  const assets = Object.entries(info?.assets ?? {}).map(([name, a]) =>
    [name, a.description, name.includes("{k}") ? templateRegExp(name) : null]);

  /** [index in /info's list, frame k or null] of an asset name; index -1 when unknown. */
  const place = (name) => {
    for (const [i, [n, , re]] of assets.entries()) {
      if (re) { const m = re.exec(name); if (m) return [i, Number(m[1])]; } else if (n === name) return [i, null];
    }
    return [-1, null];
  };

  return {
    info,
    /** Every job status, in the service's order. */
    statuses: info?.statuses ?? [],
    /** Whether a job in this status has stopped for good (no more progress events). */
    isTerminal: (status) => terminal.has(status),
    /** Extensions (".ply") of one frame's file, and of a whole sequence in one file. */
    frameFormats,
    sequenceFormats,
    /** Whether the service reads a file of this name (true when it is not known). */
    accepts: (path) => !info || inputFormats.some((ext) => path.toLowerCase().endsWith(ext)),
    /** What an asset is, for a person: its description, with the frame for per-frame assets. */
    assetLabel(name) {
      const [i, k] = place(name);
      if (i < 0) return name;
      return k === null ? assets[i][1] : `${assets[i][1]}, frame ${k + 1}`;
    },
    /** Sort key of an asset name: /info's order, per-frame assets by frame, unknown names last. */
    assetRank(name) {
      const [i, k] = place(name);
      return [i < 0 ? assets.length : i, k ?? 0];
    },
  };
}

/** Compare two asset names by contracts.assetRank. */
export function byAssetRank(contracts) {
  return (a, b) => {
    const [ia, ka] = contracts.assetRank(a), [ib, kb] = contracts.assetRank(b);
    return ia - ib || ka - kb || a.localeCompare(b);
  };
}
