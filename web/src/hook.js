// The test hook: the one global of the app, `window.__tcsr`, which only the
// browser tests (tests/test_web.py) read. The app writes its objects here and
// never reads them back, so nothing in it is an interface between modules.
//   app: {messages: [{kind, text}] shown so far, info: the last GET /info, route: the hash route}
//   job: the job page's {id, chart: LossChart, job: the job as last seen}, or null
//   viewer: the Viewer of the page shown, or null
// The router (main.js) sets job and viewer back to null on every page change.

export const testHook = { app: { messages: [], info: null, route: null }, job: null, viewer: null };

window.__tcsr = testHook;
