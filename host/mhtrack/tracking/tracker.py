"""The per-frame loop of the tracker (thesis Fig. 3.5): predict, occlusion test, fused likelihood
of every hypothesis in the usable views, update, estimate, resample, lifecycle, detection.

The tracker sees the images only through an observer of the current frame set
(:class:`mhtrack.tracking.observer.Observer`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from mhtrack.robustness.fusion import colour_usability, flow_usabilities, modality_weights
from mhtrack.tracking.claimed import claimed_distance, unhidden_distance
from mhtrack.tracking.detection import (Confirmation, candidates, filled_in_view, filled_peaks, floor_grid, grid_shape,
                                        map_peaks, mean_fill, scan_area, views_to_detect)
from mhtrack.tracking.ghosts import GHOST_CHECK_S, GHOST_DISTANCE, STILL_SPEED
from mhtrack.tracking.filters import (FilterBank, distances_to_targets, fused_distance, fused_likelihood,
                                      hold_speed, lookalike_penalties, proximity_penalties)
from mhtrack.tracking.motion import make_motion_model, speed_adapted_sigma
from mhtrack.tracking.observer import Observer
from mhtrack.tracking.target import Target

INITIAL_VELOCITY_SPREAD = 0.6  # m/s, standard deviation of a new target's particle velocities
# A candidate is refined (121 probes) only if its unrefined position passes the clean-view test with
# this much slack on the visibility and the coverage: phantoms among many people fail it by far (on
# §5.2.2 and §5.4.2, 412 attempts, 403 rejected by it, none whose refined position passes).
PRETEST_MARGIN = 0.1
# Two targets closer than this on the floor (m) are one person: bodies are wider, and a person in
# contact is registered only contact_radius (0.35 m) or more from every target. Once the younger
# has been that close for SAME_PERSON_S (s) more than it has been farther, it is dropped: a person
# registered again beside their own lagging target was followed by both to the end of the scene
# (dev suite, 2026-12-22).
SAME_PERSON_M = 0.3
SAME_PERSON_S = 1.0


def expected_motion(states: np.ndarray, owner: np.ndarray, velocities: np.ndarray,
                    flow_alone: np.ndarray) -> np.ndarray:
    """(P, 3) velocity whose image motion each hypothesis expects to see in the flow, m/s.

    While flow alone carries a target (colour weight 0, e.g. in the dark), each hypothesis expects
    its own velocity, so that the filter finds a turn from the flow; otherwise the target's
    estimated velocity, since the particles' velocity spread would only blur the evidence of
    position that colour gives.

    Args:
        states: (P, 6) particles, x y z vx vy vz; owner: (P,) their targets' rows.
        velocities: (T, 3) the targets' estimated velocities, m/s; flow_alone: (T,) bool.
    """
    return np.where(flow_alone[owner][:, None], states[:, 3:], velocities[owner])


def lookalikes(references: np.ndarray, has_reference: np.ndarray, distance: float) -> np.ndarray:
    """(T, T) bool: targets whose appearance models differ by less than ``distance``, the mean
    Bhattacharyya distance over the views where both have one (none shared: not alike); a target
    is alike to itself.

    Args:
        references: (T, M, B) normalised histograms; has_reference: (T, M) bool.
    """
    bc = np.einsum("amb,cmb->acm", np.sqrt(references), np.sqrt(references))
    d = np.sqrt(np.clip(1.0 - bc, 0.0, 1.0))
    both = has_reference[:, None, :] & has_reference[None, :, :]
    shared = both.sum(axis=2)
    mean = np.where(both, d, 0.0).sum(axis=2) / np.maximum(shared, 1)
    return ((shared > 0) & (mean < distance)) | np.eye(len(references), dtype=bool)


def lone_lookalikes(alike: np.ndarray, positions: np.ndarray, radius: float) -> np.ndarray:
    """(T,) bool: the targets with exactly one look-alike closer than ``radius`` on the floor (a
    pair of twins, not a group dressed alike); none with ``radius`` 0.

    Args:
        alike: (T, T) bool, :func:`lookalikes`; positions: (T, 3) metres.
    """
    gap = distances_to_targets(positions, positions)
    near = np.asarray(alike, bool) & (gap < radius) & ~np.eye(len(positions), dtype=bool)
    return near.sum(axis=1) == 1


def head_likelihood(fill: np.ndarray, in_view: np.ndarray, views: np.ndarray, lam) -> np.ndarray:
    """(P,) exp(-sum_m (1 - f_m)^2 / lam) over the hypothesis's views where its head box is in
    view. ``fill``: (P, M) foreground fraction of each hypothesis's head box; ``in_view``, ``views``:
    (P, M) bool; ``lam``: a float or (P,) one per hypothesis."""
    miss = np.where(in_view & views, 1.0 - fill, 0.0)
    return np.exp(-np.sum(miss ** 2, axis=1) / lam)


@dataclass
class FrameEvents:
    """What happened in one frame: events as dicts ``{"type": ..., "frame": ..., ...}``."""

    frame: int
    events: list = field(default_factory=list)

    def add(self, kind: str, **data) -> None:
        self.events.append({"type": kind, "frame": self.frame, **data})


class Tracker:
    """Multi-target tracker over M cameras.

    Args:
        cfg: the full :class:`mhtrack.config.Config`.
        n_cameras: M.
        fps: frame rate of the source (dt = 1 / fps).
        seed: seed of the particle filters' random numbers.
    """

    def __init__(self, cfg, n_cameras: int, fps: float, seed: int = 0):
        if not (cfg.areas.tracking_area and cfg.areas.detection_area):
            raise ValueError("the tracker needs its tracking and detection areas: take them from the rig "
                             "(mhtrack.pipeline.areas_in_force) or set [areas]")
        self.cfg = cfg
        self.n_cameras = n_cameras
        self.dt = 1.0 / fps
        self.rng = np.random.default_rng(seed)
        self.bank = FilterBank(cfg.tracker.particle_budget, self.rng)
        self.model = make_motion_model(cfg.tracker)
        self.targets: dict[int, Target] = {}
        self.confirmation = Confirmation(cfg.detector.confirm_frames, radius=2.5 * cfg.detector.grid_step)
        # (M,) bool views the floor scan and registration may use (None: all); a view whose
        # background model is being rebuilt leaves detection while the others carry on
        self.detection_views: np.ndarray | None = None
        # floor positions of the ghosts refused this frame: the engine re-learns the background there
        self.ghosts: list[np.ndarray] = []
        self.n_bins = cfg.background.hs_bins[0] * cfg.background.hs_bins[1] + 1  # + background
        # milliseconds of the last step: "update" (occlusion test, hypotheses, filters, lifecycle)
        # and "detection" (floor scan and registration)
        self.timings_ms: dict[str, float] = {}

    def configure(self, cfg) -> None:
        """Put the online parameters of ``cfg`` (:data:`mhtrack.snapshot.ONLINE_PARAMS`) in force
        from the next frame on. The thresholds are read from :attr:`cfg` every frame; what was
        made from the config with the tracker is made or updated here: the motion model (its
        noise), the confirmation's frames and the particle budget."""
        self.cfg = cfg
        self.model = make_motion_model(cfg.tracker)
        self.confirmation.frames = cfg.detector.confirm_frames
        if cfg.tracker.particle_budget != self.bank.particle_budget:
            self.bank.set_budget(cfg.tracker.particle_budget)

    # -- the frame --------------------------------------------------------------------------

    def step(self, frame: int, observer: Observer, lighting: list[str] | None = None) -> FrameEvents:
        """Advance every target by one frame set and look for new ones. ``lighting``: the lighting
        class per camera (colour usability), if known."""
        ev = FrameEvents(frame)
        tcfg = self.cfg.tracker
        self.ghosts = []
        t0 = time.perf_counter()
        targets = [self.targets[i] for i in self.bank.ids]  # the filters' order
        raster = None  # (target ids, (T, 3) positions) of the frame's occlusion test
        if targets:
            extra = [speed_adapted_sigma(t.speed, self.dt, tcfg.adapt_to_speed) for t in targets]
            self.bank.predict(self.model, self.dt, self.rng, extra)
            raster = (tuple(self.bank.ids), self._update(frame, targets, observer, lighting, ev))
        self._lifecycle(frame, ev)
        if self.targets and frame % max(1, round(GHOST_CHECK_S / self.dt)) == 0:
            self._drop_ghosts(frame, observer, ev)
        t1 = time.perf_counter()
        if self.cfg.detector.enabled:
            self._detect(frame, observer, ev, raster)
        for t in self.targets.values():
            t.remember(frame)
        self.timings_ms = {"update": 1e3 * (t1 - t0), "detection": 1e3 * (time.perf_counter() - t1)}
        return ev

    def _update(self, frame, targets, observer, lighting, ev) -> np.ndarray:
        """Occlusion test, modality weights, the fused likelihood of every hypothesis (Eq.
        3.12-3.13) with the proximity penalty (Eq. 3.14-3.15), update, estimate (Eq. 3.16) and
        systematic resampling; each is one pass over the bank's whole particle budget. Returns the
        (T, 3) predicted positions of the frame's occlusion test."""
        tcfg, ocfg = self.cfg.tracker, self.cfg.occlusion
        bank = self.bank
        predicted = bank.estimate()[:, :3]
        vis = observer.visible_fraction(predicted)
        positions = np.array([t.position for t in targets])
        velocities = np.array([t.velocity for t in targets])
        colour_class = colour_usability(lighting or [], self.cfg.fusion)
        flow_classes = flow_usabilities(positions, velocities, self.cfg.fusion)
        for i, t in enumerate(targets):
            t.visible_fraction = vis[i]
            t.views = (vis[i] >= ocfg.visibility_threshold) & t.has_reference
            t.weights = modality_weights(colour_class, flow_classes[i], self.cfg.fusion, self.cfg.flow.enabled)
        flow_alone = np.array([t.weights[0] == 0.0 for t in targets], bool)

        owner = bank.segments.owner
        views = np.array([t.views for t in targets])
        refs = np.array([t.reference for t in targets])
        others = predicted if tcfg.claimed_pixels and len(targets) > 1 else None
        alike = lookalikes(refs, np.array([t.has_reference for t in targets]), tcfg.lookalike_distance)
        colour, flow = observer.distances(bank.states[:, :3], owner,
                                          expected_motion(bank.states, owner, velocities, flow_alone), refs, views,
                                          others=others, masked=~alike)
        w_colour, w_flow = np.array([t.weights for t in targets]).T
        if others is not None:
            # another person's pixels are left out of each colour histogram, and where that person
            # stands in front of the hypothesis, hiding it, out of its region: that part says
            # nothing of it. A look-alike's pixels instead count as background, in front too: they
            # would match, and draw the filter onto its twin
            colour = unhidden_distance(colour, observer.claimed_fraction(bank.states[:, :3], owner, predicted,
                                                                         pairs=~alike, nearer_only=True))
            if w_flow.any():
                flow = claimed_distance(flow, observer.claimed_fraction(bank.states[:, :3], owner, predicted,
                                                                        pairs=~alike))
        updated = np.zeros(len(targets), dtype=bool)  # the others coast on their prediction
        for i, t in enumerate(targets):
            if t.weights == (0.0, 0.0):
                # neither modality can be trusted (§4.6.3): coast, and declare the target lost if
                # that lasts (a new target has no speed yet, so flow is unusable for a moment)
                t.missing_frames += 1
                t.no_modality = True
                t.state = "coasting"
                continue
            t.no_modality = False
            if t.views.sum() < tcfg.min_views:
                if t.state != "coasting":
                    ev.add("target_coasting", id=t.id, views=int(t.views.sum()))
                t.state = "coasting"
                # a prediction is no evidence: after loss_frames of it the position is a guess
                # (and the spread particles would lock onto whoever is near when views return)
                t.missing_frames += 1
                continue
            if t.state == "coasting":
                ev.add("target_resumed", id=t.id)
            t.state = "tracking"
            updated[i] = True

        d = fused_distance(colour, flow, w_colour[owner, None], w_flow[owner, None])
        pair = lone_lookalikes(alike, predicted, tcfg.lookalike_pair_radius)
        if others is not None and alike.sum() > len(targets):
            claimed = observer.claimed_fraction(bank.states[:, :3], owner, predicted, pairs=alike)
            if pair.any():
                # a twin walking beside its twin: the share that the twin claims of the target's
                # own predicted region is theirs to share, only more of it says "wrong place"
                own = observer.claimed_fraction(predicted, np.arange(len(targets)), predicted, pairs=alike)
                claimed = np.where(pair[owner, None], np.maximum(claimed - own[owner], 0.0), claimed)
            d = claimed_distance(d, claimed)
        hypothesis_views = views[owner]
        lik = fused_likelihood(d, hypothesis_views, tcfg.likelihood_lambda, bank.segments)
        lik *= proximity_penalties(bank.states[:, :2], owner, predicted[:, :2], tcfg.penalty,
                                   tcfg.penalty_distance, tcfg.penalty_factor)
        lik *= lookalike_penalties(bank.states[:, :2], owner, predicted[:, :2], alike,
                                   tcfg.lookalike_penalty_distance)
        if tcfg.head_lambda > 0:
            # nothing in the colour tells twins apart; their heads stand apart
            head_lambda = np.where(pair, tcfg.pair_head_lambda, tcfg.head_lambda)[owner]
            lik *= head_likelihood(*observer.head_fill(bank.states[:, :3]), hypothesis_views, head_lambda)
        bank.update(lik, updated)
        # the evidence that the person is there at all: pixels claimed by a neighbour are theirs
        # too (in a group in contact most of a region can be claimed)
        used = np.maximum(hypothesis_views.sum(axis=1), 1)
        rms = np.sqrt(np.sum(np.where(hypothesis_views, d, 0.0) ** 2, axis=1) / used)
        evidence = bank.mean(rms)
        estimates = bank.estimate()
        for i, t in enumerate(targets):
            if updated[i]:
                t.evidence = float(evidence[i])
                t.missing_frames = t.missing_frames + 1 if t.evidence > tcfg.loss_distance else 0
                t.vanished_frames = t.vanished_frames + 1 if t.evidence >= tcfg.vanish_distance else 0
            self._estimate(t, estimates[i])
        bank.resample(updated)
        self._hold_speed(targets, updated & flow_alone)
        self._complete_references(targets, observer, predicted)
        return predicted

    def _hold_speed(self, targets, which: np.ndarray) -> None:
        """The particles of the targets ``which`` (T,) bool keep their headings at the speed of
        their track. Flow measures a hypothesis's heading, not its speed, and under isotropic
        acceleration noise the faster particles' headings scatter less: while flow alone carries a
        target, selecting on heading alone drives its particles' speed up (2.4 times the walking
        speed on §5.3.1 in the dark)."""
        if not which.any():
            return
        bank = self.bank
        speed = np.array([t.track_speed(self.dt) for t in targets])
        rows = which[bank.segments.owner]
        bank.states[rows, 3:] = hold_speed(bank.states[rows, 3:], speed[bank.segments.owner[rows]])

    def _estimate(self, t: Target, est: np.ndarray) -> None:
        """Weighted mean ``est`` (Eq. 3.16, (6,)) smoothed exponentially around the predicted
        position (so that smoothing adds no lag to a walking target); velocity from the particles
        (CWNA) or from the smoothed motion (Brownian)."""
        a = self.cfg.tracker.smoothing
        previous = t.position.copy()
        t.position = a * (t.position + t.velocity * self.dt) + (1 - a) * est[:3]
        t.position[2] = est[2]
        if self.cfg.tracker.motion_model == "cwna":
            t.velocity = a * t.velocity + (1 - a) * est[3:]
        else:
            t.velocity = a * t.velocity + (1 - a) * (t.position - previous) / self.dt
            t.filter.states[:, 3:] = t.velocity

    def _complete_references(self, targets, observer, predicted) -> None:
        """Build the appearance model in views where it was postponed, once the target is seen
        there un-occluded (§3.5.3): visible, and its region in a clean view (``predicted`` (T, 3):
        the positions of the frame's occlusion test). A target found in contact may never have a
        clean view: its models come from the views where it is visible, its neighbours' pixels
        left out."""
        thr = self.cfg.occlusion.visibility_threshold
        todo = [i for i, t in enumerate(targets)
                if t.state == "tracking" and np.any(~t.has_reference & (t.visible_fraction >= thr))]
        if not todo:
            return
        positions = np.array([targets[i].position for i in todo])
        clean = np.array([~targets[i].has_reference & (targets[i].visible_fraction >= thr) for i in todo])
        if len(targets) > 1:
            covered = observer.claimed_fraction(positions, np.array(todo), predicted)
            clean &= covered <= self.cfg.detector.clean_overlap
        # the histograms only where a view is clean: in a crowd a target can wait for one for
        # many frames, and the histograms cost an integral-image pass per frame
        keep = clean.any(axis=1)
        if keep.any():
            hist, counts = observer.histograms(positions[keep])
            for k, i in enumerate(np.array(todo)[keep]):
                self._add_references(targets[i], clean[keep][k], hist[k], counts[k])
        for k, i in enumerate(todo):
            t = targets[i]
            if t.found_in_contact and not keep[k]:
                visible = ~t.has_reference & (t.visible_fraction >= thr)
                hist, counts = observer.histograms(positions[k:k + 1], others=np.delete(predicted, i, axis=0))
                self._add_references(t, visible, hist[0], counts[0])

    @staticmethod
    def _add_references(t: Target, views: np.ndarray, hist: np.ndarray, counts: np.ndarray) -> None:
        new = views & (counts > 0)
        t.reference[new] = hist[new]
        t.has_reference |= new

    # -- lifecycle ----------------------------------------------------------------------------

    def _lifecycle(self, frame, ev) -> None:
        tcfg = self.cfg.tracker
        x0, y0, x1, y1 = self.cfg.areas.tracking_area
        self._merge_same_person(ev)
        for t in list(self.targets.values()):
            x, y = t.position[:2]
            if not (x0 <= x <= x1 and y0 <= y <= y1):
                ev.add("target_exited", id=t.id, position=[float(x), float(y)])
                self._drop(t.id)
            elif (vanished := t.vanished_frames >= tcfg.vanish_frames) or t.missing_frames >= tcfg.loss_frames:
                reason = ("no usable modality" if t.no_modality else "too few views" if t.state == "coasting"
                          else "vanished" if vanished else "weak evidence")
                ev.add("target_lost", id=t.id, position=[float(x), float(y)], reason=reason)
                self._drop(t.id)

    def _merge_same_person(self, ev) -> None:
        """Drop each target that has been closer than ``SAME_PERSON_M`` to an older one for
        ``SAME_PERSON_S`` more than it has been farther: two targets on one person, merged into the
        nearest older one still there (``target_merged``)."""
        targets = sorted(self.targets.values(), key=lambda t: (t.first_frame, t.id))
        if len(targets) < 2:
            return
        xy = np.array([t.position[:2] for t in targets])
        gap = distances_to_targets(xy, xy)
        kept = np.ones(len(targets), bool)
        limit = max(1, round(SAME_PERSON_S / self.dt))
        for j, t in enumerate(targets):
            older = np.flatnonzero((gap[:j, j] < SAME_PERSON_M) & kept[:j])
            t.overlap_frames = t.overlap_frames + 1 if len(older) else max(t.overlap_frames - 1, 0)
            if t.overlap_frames >= limit:
                into = targets[int(older[np.argmin(gap[older, j])])]
                ev.add("target_merged", id=t.id, into=into.id, position=[float(v) for v in t.position[:2]])
                self._drop(t.id)
                kept[j] = False

    def _drop_ghosts(self, frame, observer, ev) -> None:
        """Targets standing still (under ``STILL_SPEED`` over the last ``GHOST_CHECK_S``) whose
        regions look like the floor around them in the views that show them are ghosts registered
        beside the person who walked away from them: dropped, their regions re-learned
        (:attr:`ghosts`)."""
        frames = max(2, round(GHOST_CHECK_S / self.dt))
        still = [t for t in self.targets.values()
                 if frame - t.first_frame >= frames and t.track_speed(self.dt, frames) < STILL_SPEED]
        if not still:
            return
        positions = np.array([t.position for t in still])
        match = observer.background_match(positions, np.array([t.position for t in self.targets.values()
                                                               if t not in still]).reshape(-1, 3))
        for t, m in zip(still, match):
            shown = t.views & (m < 1.0)
            if shown.sum() >= self.cfg.tracker.min_views and m[shown].mean() < GHOST_DISTANCE:
                ev.add("ghost_removed", id=t.id, position=[float(v) for v in t.position[:2]],
                       views=[int(i) for i in np.flatnonzero(shown)],
                       background_match=[round(float(v), 3) for v in m[shown]])
                self.ghosts.append(t.position.copy())
                self._drop(t.id)

    def _drop(self, target_id: int) -> None:
        self.targets.pop(target_id, None)
        self.bank.remove(target_id)

    def _free_id(self) -> int:
        i = 1
        while i in self.targets:
            i += 1
        return i

    # -- detection ----------------------------------------------------------------------------

    def _detect(self, frame, observer, ev, raster=None) -> None:
        dcfg = self.cfg.detector
        cells = floor_grid(self._scan_area(), dcfg.grid_step)
        if dcfg.occupancy_map:
            found, contact = self._map_candidates(cells, observer)
        else:
            # the whole grid is measured every frame (the same boxes, so their projections can be
            # reused); cells near existing targets are dropped afterwards
            occupancy, in_view = observer.occupancy(cells)
            in_view = self._detecting(in_view)
            clearance = self._clearance(cells)
            far = clearance >= dcfg.exclusion_radius
            found = candidates(cells[far], occupancy[far], in_view[far], dcfg.occupancy_threshold,
                               views_to_detect(in_view[far], dcfg.min_views), dcfg.exclusion_radius)
            contact = self._contact_candidates(cells, occupancy, in_view, clearance, observer)
        confirmed = self.confirmation.update(frame, found + contact)
        in_contact = [not self._clear_of_targets(p[None])[0] for p in confirmed]
        for position, beside in zip(confirmed, in_contact):
            if not beside and not self._clear_of_targets(position[None])[0]:
                continue  # beside a target registered just now: the head search will look next frame
            if not self._register(frame, position, observer, ev, raster, beside):
                # a rejected candidate must be confirmed anew before it is tried again: among many
                # people the same phantom would otherwise be tried every frame. One found by the
                # body scan waits longer each time (phantoms); a head beside tracked people, or a
                # person in the edge margin, is tried again soon (a person stepping up is refused
                # until their head stands clear, one walking in until a view more sees them clean)
                if beside or self._in_margin(position):
                    self.confirmation.forget_near(position, self.confirmation.radius)
                else:
                    self.confirmation.refuse(position)

    def _map_candidates(self, cells, observer) -> tuple[list, list]:
        """The peaks of the occupancy map over ``cells`` (C, 3), ``contact_radius`` apart, split
        into those ``exclusion_radius`` or more from every target and those nearer (but
        ``contact_radius`` or more): a tracked person is a peak of the map too, and is not found
        again. A peak needs the scan's evidence in fewer views: a box within ``FILL_REACH`` filled to
        ``occupancy_threshold`` in as many views as the scan asks to see it whole
        (:func:`filled_peaks`)."""
        dcfg = self.cfg.detector
        views = self._detecting(np.ones(self.n_cameras, bool))
        occupancy = observer.occupancy_map(cells, views, self._occupied_cells(cells))
        peaks = map_peaks(cells, occupancy, grid_shape(self._scan_area(), dcfg.grid_step), dcfg.contact_radius)
        if not peaks:
            return [], []
        peaks = filled_peaks(peaks, cells, observer, views, dcfg.occupancy_threshold, dcfg.min_views)
        if not peaks:
            return [], []
        clearance = self._clearance(np.array([p for p, _ in peaks]))
        found = [c for c, d in zip(peaks, clearance) if d >= dcfg.exclusion_radius]
        contact = [c for c, d in zip(peaks, clearance) if dcfg.contact_radius <= d < dcfg.exclusion_radius]
        return found, contact

    def _occupied_cells(self, cells) -> np.ndarray:
        """(C,) bool: the cells of ``cells`` (C, 3) nearest to the tracked targets (not those
        coasting, whose estimates are guesses), held occupied in the map so that what they explain
        is not found again; none for a target off the grid."""
        occupied = np.zeros(len(cells), bool)
        for t in self.targets.values():
            if t.state == "coasting":
                continue
            d = np.hypot(cells[:, 0] - t.position[0], cells[:, 1] - t.position[1])
            nearest = int(np.argmin(d))
            if d[nearest] <= self.cfg.detector.grid_step:
                occupied[nearest] = True
        return occupied

    def _scan_area(self) -> tuple:
        """The detection area grown by ``detector.edge_margin`` on every side, within the tracking
        area: (xmin, ymin, xmax, ymax)."""
        return scan_area(self.cfg.areas.detection_area, self.cfg.areas.tracking_area, self.cfg.detector.edge_margin)

    def _in_margin(self, position) -> bool:
        """Whether the floor point ``position`` (3,) lies in the scan's edge margin, outside the
        detection area (never with ``detector.edge_margin`` 0)."""
        x0, y0, x1, y1 = self.cfg.areas.detection_area
        inside = x0 <= position[0] <= x1 and y0 <= position[1] <= y1
        return self.cfg.detector.edge_margin > 0 and not inside

    def _detecting(self, views: np.ndarray) -> np.ndarray:
        """(..., M) bool ``views`` less those that detection may not use (:attr:`detection_views`)."""
        return views if self.detection_views is None else views & self.detection_views

    def _views_needed(self, position, observer, in_contact: bool = False) -> int:
        """Clean views a person found at ``position`` (3,) needs for registration:
        ``tracker.min_views``, and in the edge margin one more where the rig sees the position from
        that many cameras, unless found by the head beside tracked people (``in_contact``)."""
        need = self.cfg.tracker.min_views
        if self._in_margin(position) and not in_contact:
            seen = int(self._detecting(observer.occupancy(position[None])[1]).sum())
            need = max(need, min(need + 1, seen))
        return need

    def _contact_candidates(self, cells, occupancy, in_view, clearance, observer) -> list:
        """Candidates closer than ``exclusion_radius`` to a target but ``contact_radius`` or more
        from every one, where the body's silhouette is filled as for any candidate and the head
        box too, in every view that sees it whole, peaks of the head boxes' fill ``contact_radius``
        apart: the bodies of a group in contact merge into one blob on the floor scan, their heads
        do not. Whether the head is one of its own is asked at registration. ``clearance``: (n,)
        the cells' distances to the nearest target (:meth:`_clearance`)."""
        dcfg = self.cfg.detector
        if not self.targets or dcfg.contact_radius <= 0 or dcfg.contact_radius >= dcfg.exclusion_radius:
            return []
        near = (clearance < dcfg.exclusion_radius) & (clearance >= dcfg.contact_radius)
        # a coasting target's estimate is a guess: its own person would be found beside it
        coasting = [t for t in self.targets.values() if t.state == "coasting"]
        if coasting:
            near &= self._clearance(cells, coasting) >= dcfg.exclusion_radius
        need = views_to_detect(in_view, dcfg.min_views)
        pick = near & filled_in_view(occupancy, in_view, dcfg.occupancy_threshold, need)
        if not pick.any():
            return []
        head, head_in = observer.head_fill(cells[pick])
        head_in = self._detecting(head_in)
        return candidates(cells[pick], head, head_in, dcfg.head_threshold, views_to_detect(head_in, dcfg.min_views),
                          dcfg.contact_radius)

    def _clearance(self, points: np.ndarray, targets=None) -> np.ndarray:
        """(n,) distance on the floor from each point (n, 3) to the nearest of ``targets`` (default
        all), inf with none."""
        targets = list(self.targets.values()) if targets is None else targets
        if not targets:
            return np.full(len(points), np.inf)
        return distances_to_targets(np.array([t.position[:2] for t in targets]), points).min(axis=0)

    def _clear_of_targets(self, points: np.ndarray, radius: float | None = None) -> np.ndarray:
        """(n,) bool: the floor points (n, 3) at ``radius`` (default ``exclusion_radius``) or more
        from every target."""
        radius = self.cfg.detector.exclusion_radius if radius is None else radius
        return self._clearance(points) >= radius

    def _refine(self, position, observer, in_contact: bool = False) -> np.ndarray | None:
        """The position near a detection where the box's silhouette holds the most foreground: the
        appearance model is taken there, and a model taken off-centre would hold the filter
        off-centre for good. Only probes at ``exclusion_radius`` or more from every target count:
        beside a tracked person the most filled silhouette lies between the two. In contact with
        a tracked person, the most filled head box among the probes at ``contact_radius`` or more.
        None if no probe is that far."""
        dcfg = self.cfg.detector
        step = dcfg.grid_step
        offsets = np.linspace(-1.5 * step, 1.5 * step, 11)
        gx, gy = np.meshgrid(offsets, offsets, indexing="ij")
        probes = position + np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
        probes = probes[self._clear_of_targets(probes, dcfg.contact_radius if in_contact else None)]
        if not len(probes):
            return None
        fill, in_view = observer.head_fill(probes) if in_contact else observer.occupancy(probes)
        in_view = self._detecting(in_view)
        return probes[int(np.argmax(mean_fill(fill, in_view)))]

    def _clean_views(self, position, others, observer, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(M,) bool views where a box at ``position`` is visible at least ``visibility_threshold``
        and the regions of the ``others`` (T, 3) cover at most ``detector.clean_overlap`` of its
        region, both with ``margin`` of slack; and its (M,) visible fractions."""
        vis = observer.visible_beside(position[None], others)[0]
        visible = self._detecting(vis >= self.cfg.occlusion.visibility_threshold - margin)
        if len(others):
            # the candidate's index is none of the others': every cell they show counts
            covered = observer.claimed_fraction(position[None], np.array([len(others)]), others)[0]
            visible &= covered <= self.cfg.detector.clean_overlap + margin
        return visible, vis

    def _register(self, frame, position, observer, ev, raster=None, in_contact: bool = False) -> bool:
        """Occlusion test at the new position, appearance from the clean views only, at least the
        tracker's ``min_views`` of them (§3.5.3), one more in the scan's edge margin
        (:meth:`_views_needed`). A view is clean where the new box is visible and
        the tracked targets' regions cover at most ``detector.clean_overlap`` of its region, in front
        of it or behind: a "phantom" where the view cones of people already tracked cross fills its
        box in every view with their pixels, but in no view without overlapping them.
        ``raster``: (target ids, (T, 3) positions) of the frame's occlusion test, if any.
        ``in_contact``: the candidate stands closer than ``exclusion_radius`` to a tracked person,
        and was found by its head (:meth:`_contact_candidates`). Its region overlaps its
        neighbours' in most views, so its appearance comes from the views where it is visible,
        its neighbours' pixels left out.
        Returns whether a target was registered."""
        min_views, dcfg = self._views_needed(position, observer, in_contact), self.cfg.detector
        others = np.array([t.position for t in self.targets.values()]).reshape(-1, 3)
        # the pre-test asks about the frame's occlusion raster, ready in the observer, while it
        # holds the same targets (their predicted positions, a few centimetres from the estimates)
        near = raster[1] if raster is not None and raster[0] == tuple(self.bank.ids) else others
        if (not in_contact and len(others)
                and self._clean_views(position, near, observer, PRETEST_MARGIN)[0].sum() < min_views):
            return False
        position = self._refine(position, observer, in_contact)
        if position is None:
            return False
        min_views = self._views_needed(position, observer, in_contact)
        if in_contact:
            # where the heads of a group leave a gap, the head box is filled in every view by the
            # tracked people around it, in front of it or behind: a head of its own is seen clear
            # of their silhouettes in at least min_views views, and what they leave of it filled
            fill, fill_in = observer.head_fill(position[None])
            fill_in = self._detecting(fill_in)
            claimed, free_fill = observer.head_claimed(position[None], others)
            own = fill_in & (fill >= dcfg.head_threshold) & (claimed <= dcfg.head_clear)
            if np.sum(own & (free_fill >= dcfg.head_threshold)) < min_views:
                return False
            vis = observer.visible_beside(position[None], others)[0]
            visible = self._detecting(vis >= self.cfg.occlusion.visibility_threshold)
            hist, counts = observer.histograms(position[None], others=others)
        else:
            visible, vis = self._clean_views(position, others, observer)
            if visible.sum() < min_views:
                return False
            hist, counts = observer.histograms(position[None])
        has_ref = visible & (counts[0] > 0)
        if has_ref.sum() < min_views:
            return False
        match = observer.background_match(position[None], others)[0]
        if match[has_ref].mean() < GHOST_DISTANCE:
            # its clean views show it as the floor around it: the background revealed where
            # someone stood while the model learned, not a person
            self.ghosts.append(position.copy())
            ev.add("ghost_removed", position=[float(v) for v in position[:2]],
                   views=[int(i) for i in np.flatnonzero(has_ref)],
                   background_match=[round(float(v), 3) for v in match[has_ref]])
            return False
        reference = np.zeros((self.n_cameras, self.n_bins))
        reference[has_ref] = hist[0][has_ref]
        tid = self._free_id()
        velocity = np.zeros(3)
        # a person is detected already walking, at an unknown velocity: a broad prior of walking
        # speeds lets the filter find it in a few frames instead of accelerating from rest
        filt = self.bank.add(tid, position, velocity, spread=self.cfg.detector.grid_step,
                             velocity_spread=INITIAL_VELOCITY_SPREAD if self.cfg.tracker.motion_model == "cwna" else 0.0)
        self.targets[tid] = Target(tid, filt, position.copy(), velocity, reference, has_ref, frame,
                                   visible_fraction=vis, found_in_contact=in_contact)
        self.confirmation.forget_near(position, dcfg.contact_radius if in_contact else dcfg.exclusion_radius)
        ev.add("target_registered", id=tid, position=[float(v) for v in position[:2]],
               views=[int(i) for i in np.flatnonzero(has_ref)], contact=in_contact,
               background_match=[round(float(v), 3) for v in match[has_ref]])
        return True
