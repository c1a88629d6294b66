import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from vidbot_jax import geometry as g
from vidbot_jax import guidance, raycast, tsdf

jax.config.update("jax_enable_x64", False)

H, W = 96, 128
K = g.intrinsics_matrix(110.0, 110.0, 63.5, 47.5)


@pytest.fixture(scope="module")
def box_volume():
    """A box obstacle 0.3 m wide centred at z = 1.0 in front of a wall at 1.8 m (guidance TSDF)."""
    shapes = [raycast.Plane((0, 0, 1.0), 1.8), raycast.Box((0.0, 0.0, 1.0), (0.15, 0.15, 0.15))]
    depth, _ = raycast.render_depth(shapes, np.asarray(K), H, W)
    return tsdf.tsdf_from_depth(depth, K, 64, trunc_voxels=4, unknown_free=False)


def random_traj(key, n=4, h=6):
    return jax.random.normal(key, (n, h, 3)) * 0.2 + jnp.array([0.0, 0.0, 1.0])


def test_goal_cost_is_squared_distance_to_nearest_candidate():
    traj = random_traj(jax.random.key(0))
    goals = jax.random.normal(jax.random.key(1), (7, 3))
    cost = guidance.goal_cost(traj, goals)
    end = np.asarray(traj[:, -1])
    expected = np.min(np.sum((end[:, None] - np.asarray(goals)[None]) ** 2, -1), -1)
    np.testing.assert_allclose(cost, expected, rtol=1e-5)
    # A mask removes candidates.
    mask = jnp.zeros(7, bool).at[3].set(True)
    np.testing.assert_allclose(guidance.goal_cost(traj, goals, mask),
                               np.sum((end - np.asarray(goals)[3]) ** 2, -1), rtol=1e-5)


def test_path_cost_is_summed_squared_waypoint_distance_and_switches_off():
    traj = random_traj(jax.random.key(0))
    path = jax.random.normal(jax.random.key(1), traj.shape[1:])
    expected = np.sum((np.asarray(traj) - np.asarray(path)) ** 2, axis=(-2, -1))
    np.testing.assert_allclose(guidance.path_cost(traj, path), expected, rtol=1e-5)
    np.testing.assert_allclose(guidance.path_cost(traj, path, jnp.asarray(False)), 0.0)
    # Its gradient pulls each waypoint toward its counterpart.
    g = jax.grad(lambda t: jnp.sum(guidance.path_cost(t, path)))(traj)
    np.testing.assert_allclose(g, 2.0 * (np.asarray(traj) - np.asarray(path)), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="path must have shape"):
        guidance.path_cost(traj, path[:-1])


def test_contact_cost_uses_first_waypoint():
    traj = random_traj(jax.random.key(2))
    contacts = jnp.asarray(traj[1, 0])[None]
    assert float(guidance.contact_cost(traj, contacts)[1]) == pytest.approx(0.0, abs=1e-10)


def test_normal_cost_zero_along_normal_and_finite_grad_at_zero_displacement():
    n = jnp.array([0.0, 0.6, 0.8])
    s = jnp.linspace(0.0, 0.3, 10)[:, None]
    start = jnp.array([0.1, 0.2, 1.0])
    along = start + s * n
    against = start - s * n
    for t in (along, against):
        # the first displacement (h = 2) is nonzero here; the zero term is h = 1, which is excluded
        assert float(guidance.normal_cost(t[None], n)[0]) == pytest.approx(0.0, abs=1e-10)
    sideways = start + s * jnp.array([1.0, 0.0, 0.0])
    assert float(guidance.normal_cost(sideways[None], n)[0]) == pytest.approx(2.0, abs=1e-5)
    # Zero-length first displacement: waypoint 2 equals waypoint 1.
    t = along.at[1].set(start)
    grad = jax.grad(lambda x: guidance.normal_cost(x, n).sum())(t[None])
    assert bool(jnp.isfinite(grad).all())
    still = jnp.broadcast_to(start, (1, 10, 3))
    grad = jax.grad(lambda x: guidance.normal_cost(x, n).sum())(still)
    assert bool(jnp.isfinite(grad).all())


def test_normal_cost_sign_per_trajectory_charges_a_start_against_the_path():
    n = jnp.array([0.0, 0.6, 0.8])
    start = jnp.array([0.1, 0.2, 1.0])
    s = jnp.linspace(0.0, 0.3, 10)[:, None]
    along = start + s * n
    for sign in guidance.NORMAL_SIGNS:  # a path along +n or -n costs nothing either way
        assert float(guidance.normal_cost(along[None], n, sign=sign)[0]) == pytest.approx(0.0, abs=1e-10)
        assert float(guidance.normal_cost((2 * start - along)[None], n, sign=sign)[0]) == pytest.approx(
            0.0, abs=1e-10)
    # two waypoints (of 9 displacements) first step back along -n, then the path goes along +n
    hook = along.at[1].set(start - 0.01 * n).at[2].set(start - 0.02 * n)
    assert float(guidance.normal_cost(hook[None], n, sign="waypoint")[0]) == pytest.approx(0.0, abs=1e-6)
    # one sign: each of the two costs ||-n - n||^2 = 4
    assert float(guidance.normal_cost(hook[None], n, sign="trajectory")[0]) == pytest.approx(8.0 / 9.0, abs=1e-5)
    grad = jax.grad(lambda x: guidance.normal_cost(x, n, sign="trajectory").sum())(hook[None])
    assert bool(jnp.isfinite(grad).all()) and float(jnp.abs(grad[0, 1]).sum()) > 0.0
    with pytest.raises(ValueError, match="normal_sign must be one of"):
        guidance.normal_cost(hook[None], n, sign="both")
    with pytest.raises(ValueError, match="normal_sign must be one of"):
        guidance.CostOptions(normal_sign="per_step")
    opts = guidance.CostOptions(normal_sign="trajectory")
    assert guidance.CostOptions().normal_sign == "waypoint"  # eq. 7 as typeset; the shipped release overrides it
    assert opts.normal_sign == "trajectory"


def test_softened_normal_cost_bounds_the_first_waypoints_gradient():
    n = jnp.array([0.0, 0.0, 1.0])
    start = jnp.array([0.1, 0.2, 1.0])
    s = jnp.linspace(0.0, 0.3, 31)[:, None]
    far = start + s * jnp.array([0.0, 0.6, 0.8])  # 37 degrees off the normal
    exact = float(guidance.normal_cost(far[None], n)[0])
    # far from the start the softened direction is the unit one; near it the terms shrink towards 1
    assert float(guidance.normal_cost(far[None], n, soften=1e-4)[0]) == pytest.approx(exact, rel=1e-3)
    # a waypoint 1 mm from the start, 45 degrees off n: its gradient is ~1 / |d| exact, ~1 / soften softened
    near = jnp.broadcast_to(start, (31, 3)).at[1:].set(far[1:]).at[1].set(start + 7.07e-4 * jnp.array([1.0, 0, 1.0]))
    g_exact = jax.grad(lambda x: guidance.normal_cost(x, n).sum())(near[None])[0, 1]
    g_soft = jax.grad(lambda x: guidance.normal_cost(x, n, soften=0.02).sum())(near[None])[0, 1]
    assert float(jnp.linalg.norm(g_exact)) > 10 * float(jnp.linalg.norm(g_soft))
    with pytest.raises(ValueError, match="soften must be >= 0"):
        guidance.normal_cost(far[None], n, soften=-0.01)
    with pytest.raises(ValueError, match="normal_soften must be >= 0"):
        guidance.CostOptions(normal_soften=-1.0)


def test_collision_cost_gradient_points_out_of_obstacle(box_volume):
    # One hand point, a trajectory whose later waypoints put it inside the box (front face at z = 0.85).
    start = jnp.array([0.05, 0.0, 0.7])
    hand = start[None]  # hand points are placed at the grasp pose, i.e. at waypoint 1
    inside = jnp.array([0.05, 0.0, 0.95])
    traj = jnp.stack([start, inside])[None]
    cost = guidance.collision_cost(traj, hand, box_volume)
    assert float(cost[0]) > 0.0
    grad = jax.grad(lambda t: guidance.collision_cost(t, hand, box_volume).sum())(traj)
    g_end = grad[0, 1]
    # Descending the cost moves the point toward the nearest face (the front, -z): gradient has +z.
    assert float(g_end[2]) > 0.0
    step = traj.at[0, 1].add(-0.05 * g_end / jnp.linalg.norm(g_end))
    assert float(guidance.collision_cost(step, hand, box_volume)[0]) < float(cost[0])
    # The start is not optimised.
    np.testing.assert_allclose(grad[0, 0], 0.0)


def test_collision_cost_free_space_is_zero_and_outside_value(box_volume):
    hand = jnp.array([[0.0, 0.0, 0.2]])
    traj = jnp.array([[[0.0, 0.0, 0.2], [0.0, 0.0, 0.25]]])
    assert float(guidance.collision_cost(traj, hand, box_volume)[0]) == pytest.approx(0.0)
    away = jnp.array([[[0.0, 0.0, 0.2], [50.0, 0.0, 0.2]]])
    assert float(guidance.collision_cost(away, hand, box_volume, outside_value=0.0)[0]) == pytest.approx(0.2)
    assert float(guidance.collision_cost(away, hand, box_volume, outside_value=1.0)[0]) == pytest.approx(0.0)


def test_check_grads_on_every_cost(box_volume):
    traj = random_traj(jax.random.key(3), n=2, h=5) * jnp.array([1.0, 1.0, 0.5]) + jnp.array([0, 0, 0.1])
    goals = jax.random.normal(jax.random.key(4), (5, 3))
    hand = jax.random.normal(jax.random.key(5), (8, 3)) * 0.03
    n = jnp.array([0.0, 0.0, 1.0])
    fns = [
        lambda t: guidance.goal_cost(t, goals),
        lambda t: guidance.contact_cost(t, goals),
        lambda t: guidance.normal_cost(t, n, stop_start_gradient=False),
        lambda t: guidance.collision_cost(t, hand, box_volume, stop_start_gradient=False),
    ]
    for f in fns:
        check_grads(f, (traj,), order=1, modes=("rev",), eps=1e-3, atol=5e-2, rtol=5e-2)


def test_total_cost_terms_weights_and_vmap_equals_loop(box_volume):
    traj = random_traj(jax.random.key(6), n=5, h=8)
    goals = jax.random.normal(jax.random.key(7), (6, 3))
    hand = jax.random.normal(jax.random.key(8), (16, 3)) * 0.03
    scene = guidance.make_scene(goals, goals[:2], jnp.array([0.0, 0.0, 1.0]), hand, box_volume)
    w = guidance.GuidanceWeights(goal=1.0, collide=2.0, normal=3.0, contact=4.0)
    total, terms = guidance.total_cost(traj, scene, w)
    assert total.shape == (5,)
    np.testing.assert_allclose(
        total, terms["goal"] + 2 * terms["collide"] + 3 * terms["normal"] + 4 * terms["contact"], rtol=1e-5)
    looped = jnp.stack([guidance.total_cost(t, scene, w)[0] for t in traj])
    vmapped = jax.vmap(lambda t: guidance.total_cost(t, scene, w)[0])(traj)
    np.testing.assert_allclose(vmapped, looped, rtol=1e-5)
    np.testing.assert_allclose(total, looped, rtol=1e-5)


def test_per_sample_gradients_do_not_shrink_with_batch(box_volume):
    goals = jax.random.normal(jax.random.key(9), (6, 3))
    scene = guidance.make_scene(goals, goals, jnp.array([0.0, 0.0, 1.0]), jnp.zeros((4, 3)), box_volume)
    traj = random_traj(jax.random.key(10), n=40, h=8)

    def grad_first(batch):
        return jax.grad(lambda t: guidance.total_cost(t, scene)[0].sum())(batch)[0]

    np.testing.assert_allclose(grad_first(traj[:1]), grad_first(traj), rtol=1e-4, atol=1e-5)


def test_bad_inputs_raise(box_volume):
    goals = jnp.ones((3, 3))
    with pytest.raises(ValueError, match="traj"):
        guidance.goal_cost(jnp.ones((4, 5, 2)), goals)
    with pytest.raises(ValueError, match="traj"):
        guidance.goal_cost(jnp.ones((3,)), goals)
    with pytest.raises(ValueError, match="goals.*empty"):
        guidance.goal_cost(jnp.ones((2, 5, 3)), jnp.zeros((0, 3)))
    with pytest.raises(ValueError, match="goal_valid"):
        guidance.goal_cost(jnp.ones((2, 5, 3)), goals, jnp.zeros(3, bool))
    with pytest.raises(ValueError, match="traj contains NaN"):
        guidance.normal_cost(jnp.full((1, 4, 3), jnp.nan), jnp.array([0.0, 0, 1]))
    with pytest.raises(ValueError, match="hand_points"):
        guidance.collision_cost(jnp.ones((1, 4, 3)), jnp.ones((5, 2)), box_volume)


def test_presets_by_verb():
    assert guidance.preset_for_instruction("Open the microwave").name == "articulate"
    assert guidance.preset_for_instruction("push the drawer").normal == 200.0
    p = guidance.preset_for_instruction("pick up the kettle")
    assert (p.normal, p.tsdf_resolution, p.include_object_points) == (10.0, 128, True)
    assert guidance.preset_for_instruction("wave at the robot").name == "pick"  # "other" -> pick preset
    with pytest.raises(ValueError, match="instruction"):
        guidance.verb_of("  ")


def test_contact_normal_from_depth_of_tilted_plane():
    # Plane through (0, 0, 1) with normal (0, -sin a, -cos a) (facing the camera, tilted up).
    a = np.deg2rad(30)
    n_true = np.array([0.0, -np.sin(a), -np.cos(a)])
    depth, _ = raycast.render_depth([raycast.Plane(tuple(n_true), float(n_true @ np.array([0, 0, 1.0])))],
                                    np.asarray(K), H, W)
    assert depth[47, 64] == pytest.approx(1.0, abs=5e-3)
    uv = jnp.array([[60.0, 40.0], [70.0, 50.0], [64.0, 45.0], [55.0, 52.0]])
    z = jnp.asarray(depth)[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    contacts = g.backproject_pixels(uv, z, K)
    n = guidance.estimate_contact_normal(depth, K, contacts)
    assert float(jnp.abs(jnp.dot(n, jnp.asarray(n_true, jnp.float32)))) > 0.999
    assert float(jnp.dot(n, contacts[0])) < 0  # faces the camera


def test_contact_normal_radius_drops_points_across_a_depth_edge():
    """A handle bar 4.6 cm in front of a door, contact samples on its front face (normal -z). A 7-pixel window
    straddles the bar's edges and mixes in the door's points, which tilts the normal; with a 3 cm radius
    around each sample only the bar's face counts."""
    shapes = [raycast.Plane((0.0, 0.0, -1.0), -1.2), raycast.Box((0.0, 0.0, 1.16), (0.1, 0.006, 0.006))]
    depth, _ = raycast.render_depth(shapes, np.asarray(K), H, W)
    contacts = jnp.array([[x, y, 1.154] for x in (-0.04, 0.0, 0.04) for y in (-0.006, 0.006)], jnp.float32)
    mixed = guidance.estimate_contact_normal(depth, K, contacts, window=7)
    assert float(jnp.abs(mixed[2])) < 0.9  # more than 25 degrees off
    bounded = guidance.estimate_contact_normal(depth, K, contacts, window=7, radius=0.03)
    np.testing.assert_allclose(bounded, [0.0, 0.0, -1.0], atol=0.01)
    with pytest.raises(ValueError, match="radius"):
        guidance.estimate_contact_normal(depth, K, contacts, window=31, radius=-1.0)


def test_contact_normal_two_means_picks_larger_cluster():
    # Two planes meeting at an edge: most contact samples on the front face (normal -z).
    shapes = [raycast.Box((0.0, 0.0, 1.2), (0.3, 0.3, 0.2))]
    depth, _ = raycast.render_depth(shapes, np.asarray(K), H, W)
    uv = jnp.stack([jnp.linspace(40, 80, 12), jnp.full(12, 47.0)], -1)
    z = jnp.asarray(depth)[47, uv[:, 0].astype(int)]
    contacts = g.backproject_pixels(uv, z, K)
    n = guidance.estimate_contact_normal(depth, K, contacts)
    np.testing.assert_allclose(n, [0.0, 0.0, -1.0], atol=1e-3)


def test_sample_surface_points_primitives_and_mesh():
    import trimesh

    prims = [guidance.Primitive("box", (0.05, 0.01, 0.02)), guidance.Primitive("sphere", (0.01,), (0.1, 0, 0))]
    pts = guidance.sample_surface_points(prims, 256, seed=0)
    assert pts.shape == (256, 3) and pts.dtype == np.float32
    np.testing.assert_array_equal(pts, guidance.sample_surface_points(prims, 256, seed=0))
    on_box = np.all(np.abs(pts) <= np.array([0.05, 0.01, 0.02]) + 1e-6, -1)
    on_sphere = np.abs(np.linalg.norm(pts - [0.1, 0, 0], axis=-1) - 0.01) < 2e-3
    assert np.all(on_box | on_sphere)
    mesh_pts = guidance.sample_surface_points(trimesh.creation.icosphere(radius=0.02), 100, seed=1)
    np.testing.assert_allclose(np.linalg.norm(mesh_pts, axis=-1), 0.02, atol=1e-3)
    with pytest.raises(ValueError, match="primitive kind"):
        guidance.sample_surface_points([guidance.Primitive("cone", (1.0,))], 10)


def test_grasp_frame_is_rigid_with_z_along_approach():
    T = guidance.grasp_frame(jnp.array([0.1, 0.2, 1.0]), jnp.array([0.0, 0.0, 2.0]))
    R = T[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
    np.testing.assert_allclose(R[:, 2], [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(T[:3, 3], [0.1, 0.2, 1.0], atol=1e-7)


def test_contact_normal_without_depth_raises():
    with pytest.raises(ValueError, match="no valid depth"):
        guidance.estimate_contact_normal(jnp.zeros((H, W)), K, jnp.array([[0.0, 0.0, 1.0]]))


def test_collision_field_matches_exact_cost(box_volume):
    hand = jnp.array([0.0, 0.0, 0.6]) + 0.03 * jax.random.normal(jax.random.key(11), (64, 3))
    field = guidance.collision_field(hand, box_volume, 0.6, resolution=48)
    start = jnp.array([0.0, 0.0, 0.6])
    traj = start + jnp.cumsum(0.04 * jax.random.normal(jax.random.key(12), (8, 10, 3)), axis=1)
    traj = traj.at[:, 0].set(start)
    exact = guidance.collision_cost(traj, hand, box_volume)
    approx = guidance.collision_cost_field(traj, field)
    # Interpolating the tabulated c(d) at 2.6 cm spacing: within a few percent of the margin.
    np.testing.assert_allclose(approx, exact, atol=0.01)
    g = jax.grad(lambda t: guidance.collision_cost_field(t, field).sum())(traj)
    assert bool(jnp.isfinite(g).all())
    with pytest.raises(ValueError, match="collision"):
        guidance.CostOptions(collision="fast")


def test_collision_margin_in_metres_pays_only_near_or_inside_surfaces():
    # A wall at z = 1.0 seen head on, a coarse volume truncated far away (as the 32^3 frustum cube is).
    depth, _ = raycast.render_depth([raycast.Plane((0, 0, 1.0), 1.0)], np.asarray(K), H, W)
    vol = tsdf.tsdf_from_depth(depth, K, 32, trunc_voxels=30, unknown_free=False)
    assert float(vol.truncation) > 1.0  # the original's scale: 0.2 of it is tens of centimetres
    hand = jnp.zeros((1, 3)) + jnp.array([0.0, 0.0, 0.5])

    def cost(z, **kw):
        traj = jnp.array([[[0.0, 0.0, 0.5], [0.0, 0.0, z]]])
        return float(guidance.collision_cost(traj, hand, vol, **kw)[0])

    # 10 cm in front of the wall: paid at the original's scale, free with a 2 cm margin.
    assert cost(0.9) > 0.1 and cost(0.9, margin_m=0.02) == pytest.approx(0.0, abs=1e-6)
    # 1 cm in front: half the margin left -> 0.2 * (1 - 0.01 / 0.02); 2 cm inside: 0.2 * (1 + 0.02 / 0.02).
    assert cost(0.99, margin_m=0.02) == pytest.approx(0.1, abs=0.01)
    assert cost(1.02, margin_m=0.02) == pytest.approx(0.4, abs=0.02)
    # The tabulated field follows the same option.
    field = guidance.collision_field(hand, vol, 0.6, resolution=61, margin_m=0.02)
    traj = jnp.array([[[0.0, 0.0, 0.5], [0.0, 0.0, 1.02]]])
    assert float(guidance.collision_cost_field(traj, field)[0]) == pytest.approx(0.4, abs=0.03)
    with pytest.raises(ValueError, match="collision_margin_m"):
        guidance.CostOptions(collision_margin_m=-0.01)
