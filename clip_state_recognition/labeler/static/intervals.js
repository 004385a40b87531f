// clip-state label: interval arithmetic of the labelling page (no dependencies).
// An interval list is sorted, disjoint [start, end) pairs in seconds after the bag's start;
// a lane is {in_view: list or null (always in view), holds: list}, as in labels.yaml.
"use strict";

window.LabelIntervals = (() => {
  function normalize(list) {
    const items = list.filter(([s, e]) => e > s).map(([s, e]) => [s, e])
      .sort((a, b) => a[0] - b[0]);
    const out = [];
    for (const item of items) {
      const last = out[out.length - 1];
      if (last && item[0] <= last[1]) last[1] = Math.max(last[1], item[1]);
      else out.push(item);
    }
    return out;
  }
  const union = (a, b) => normalize([...a, ...b]);
  function subtract(list, [s, e]) {
    const out = [];
    for (const [a, b] of list) {
      if (b <= s || a >= e) { out.push([a, b]); continue; }
      if (a < s) out.push([a, s]);
      if (b > e) out.push([e, b]);
    }
    return out;
  }
  function intersect(list, within) {
    const out = [];
    for (const [a, b] of list) {
      for (const [c, d] of within) {
        const s = Math.max(a, c), e = Math.min(b, d);
        if (e > s) out.push([s, e]);
      }
    }
    return normalize(out);
  }
  function contains(list, t) {
    let lo = 0, hi = list.length - 1;
    while (lo <= hi) {
      const mid = (lo + hi) >> 1;
      if (list[mid][1] <= t) lo = mid + 1;
      else if (list[mid][0] > t) hi = mid - 1;
      else return true;
    }
    return false;
  }
  function labelAt(lane, t) {
    if (lane.in_view !== null && !contains(lane.in_view, t)) return null;
    return contains(lane.holds, t) ? 1 : -1;
  }

  return { normalize, union, subtract, intersect, contains, labelAt };
})();
