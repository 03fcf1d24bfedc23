"""The paper's parameters: the one place where each default lives.

Values from Rodríguez-Martínez et al., "Efficient Learning-Based Robotic Navigation Using
Feature-Based RGB-D Pose Estimation and Topological Maps", Entropy 2025, 27(6), 641.
Where the paper gives a range, the default is the value it used most and the
range is noted.
"""

from __future__ import annotations

import math

# Agent motion (section 5.2): fixed for the whole experimentation.
D_STEP_M = 0.25
THETA_STEP_DEG = 10.0
THETA_STEP_RAD = math.radians(THETA_STEP_DEG)

# Camera (section 5.2; docs/architecture.md, "Conventions").
IMAGE_SIZE = 256
HFOV_DEG = 90.0

# Similarity thresholds (Table 2).
EPS_SELECT = 0.90  # visual memory keyframe selection, paper 0.90 - 0.95
# topnav's, not the paper's: A2 keeps at least one frame in this many (one step each: 1 m or
# 40 deg), so that no keyframe lies beyond registration's reach of the one before it. On a
# corridor whose views all look alike, similarity alone left 2.25 m between keyframes, which
# XFeat could not register across. 0: similarity alone, as in the paper.
MAX_KEYFRAME_GAP = 4
EPS_VISUAL = 0.94  # topological map edges, paper 0.88 - 0.95
EPS_NAV = 0.84  # low-similarity recovery during navigation, paper 0.83 - 0.84 (ResNet50)
# eps_nav depends on the embedder (beyond the paper, which used ResNet50 alone): the planner
# takes the one of the model its run's embeddings name, unless it is given. EfficientNet-
# Lite0's cosines are compressed: views a step or two off a keyframe score 0.78-0.83 there, a
# scene change in view 0.6-0.7, and on 12 runs of the variants suite (castle and room, seeds
# 1-3), a median 30% of the frames scored below 0.84 against their active keyframe, 9% below
# 0.75. 0.75 is the value every suite has run with since the paper suite.
EPS_NAV_BY_EMBEDDER = {"resnet50": EPS_NAV, "efficientnet-lite0": 0.75}

# Geometric criteria (section 4.2.2) and obstacle distance (section 4.3.3).
EPS_Z_M = 0.3
EPS_LATERAL = 0.5
EPS_DISTANCE_M = 0.1
# A map's near edges (beyond the paper: keyframe j within a step of keyframe i, reached by
# turning in place) need a turn at least this large. A near pair that needs none is far more
# often a look-alike registered onto itself than a neighbour: in the castle's gallery, 8 of
# 66 such edges joined keyframes 1.7-4 m apart, all under 10 deg; over seven maps, none of
# 86 at 15 deg or more did. A true neighbour that needs no turn is joined to the keyframes
# ahead anyway.
NEAR_MIN_TURN_DEG = 15.0

# Navigator MLP (section 5.2.1).
MLP_HIDDEN = (100, 50)
MLP_MAX_ITER = 1500
MLP_ACTIVATIONS = ("tanh", "relu")
MLP_SOLVERS = ("adam", "sgd")
MLP_TEST_FRACTION = 0.2

# Actions: the navigator's four classes and the terminal one.
ACTIONS = ("forward", "left", "right", "update")
ALL_ACTIONS = (*ACTIONS, "finish")

# topnav's, not the paper's (which tuned eps_visual per scene, Table 2): `map build` without
# --eps-visual chooses it from the memories (topnav.mapping.thresholds): the lowest cosine
# threshold at which this fraction of the registered candidate pairs above it register ok
# (the views overlap), within EPS_VISUAL_RANGE (its low end: the candidate pairs' floor).
EPS_VISUAL_TARGET_PRECISION = 0.9
EPS_VISUAL_RANGE = (0.80, 0.96)
EPS_VISUAL_BIN = 0.01  # similarity bins: the sample's strata and the precision curve's steps
EPS_VISUAL_PAIRS_PER_BIN = 40  # registrations per bin at most (a bounded cost)
EPS_VISUAL_MIN_PAIRS = 20  # judged pairs above a threshold before its precision counts
# topnav's: an edge that join_memories adds below the chosen eps_visual (where look-alikes
# pass) must agree with its neighbours: for at least JOIN_AGREEMENT pairs of the next or
# previous keyframes of both routes, their registration matches the one composed through the
# edge within JOIN_AGREE_M and JOIN_AGREE_DEG. On the castle's join (seed 1), the neighbours
# of the 8 of 58 edges that put a place 1.1-10 m off disagreed by 1.1 m or more (or did not
# register), those of the true ones by up to 0.83 m: at 0.5 m, 4 of the 50 true edges went
# too, one of them the way a variants task needed; at 1 m (the bench's own measure of a
# look-alike, bench.nav.LOOK_ALIKE_M), 1.
JOIN_AGREEMENT = 2
# topnav's: join_keyframes tries, for each keyframe another memory does not reach (or that
# reaches no keyframe of it), its JOIN_SHORTLIST most alike keyframes of that memory by
# embedding not registered before, with cosine above JOIN_FLOOR.
JOIN_SHORTLIST = 3
# A keyframe join comes from a pair ranked by embedding alone, below any threshold, so its
# neighbours must agree more closely: on the castle's paper map, at 1 m one join that put a
# keyframe 3.3 m off passed; at 0.5 m none did, and the joins left no ground-truth link out.
JOIN_KEYFRAME_AGREE_M = 0.5
JOIN_MARGIN = 0.08
JOIN_FLOOR = 0.70
JOIN_AGREE_M = 1.0
JOIN_AGREE_DEG = 15.0
