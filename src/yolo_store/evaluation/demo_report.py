"""What ``make demo`` prints and draws (no rospy): the object table, the comparison of a
restored map with the previous run's, and the top-down map image."""
import os

import numpy as np

from yolo_store.conversions import tum
from yolo_store.conversions.cloud import depth_to_xyz
from yolo_store.evaluation.map_quality import MapEntry, match
from yolo_store.conversions.transforms import apply, pose_to_matrix

SHAPE_COLORS = {'cube': (0.1, 0.75, 0.1), 'sphere': (0.9, 0.1, 0.1), 'cylinder': (0.1, 0.3, 0.95)}


def entries_from_map_objects(objects):
    """MapEntry list of yolo_store/MapObject messages (GetObjects response)."""
    return [MapEntry(o.label, o.position.x, o.position.y, o.position.z, o.size.x, o.size.y, o.size.z,
                     extra=dict(id=o.id, shape=o.shape, weight=round(o.weight, 3), times_seen=o.times_seen))
            for o in objects]


def sort_entries(entries):
    return sorted(entries, key=lambda e: (e.label, e.x, e.y, e.z))


def object_table(entries):
    """The demo's table: label, x, y, z, size, shape, weight, times seen."""
    lines = ['%-14s %7s %7s %7s  %-17s %-9s %7s %6s' % ('label', 'x [m]', 'y [m]', 'z [m]', 'size [m]',
                                                         'shape', 'weight', 'seen')]
    for e in sort_entries(entries):
        lines.append('%-14s %7.2f %7.2f %7.2f  %-17s %-9s %7.1f %6s' % (
            e.label, e.x, e.y, e.z, '%.2fx%.2fx%.2f' % (e.lx, e.ly, e.lz), e.extra.get('shape', ''),
            float(e.extra.get('weight', 0) or 0), e.extra.get('times_seen', '')))
    return '\n'.join(lines)


def compare_maps(current, previous, tolerance=1e-3):
    """(same, only_now, only_before, max_difference): one-to-one same-label matching within
    ``tolerance`` metres of the objects of two maps."""
    pairs = match(current, previous, tolerance)
    matched_now = {i for i, _, _ in pairs}
    matched_before = {j for _, j, _ in pairs}
    return (len(pairs), [current[i] for i in range(len(current)) if i not in matched_now],
            [previous[j] for j in range(len(previous)) if j not in matched_before],
            max([d for _, _, d in pairs], default=0.0))


def floor_cloud(folder, every=10, stride=6, max_frames=0, depth_scale=tum.TUM_DEPTH_SCALE,
                intrinsics=tum.TUM_FR1_INTRINSICS, max_range=4.0):
    """Points (N, 3) in the map frame and their colours (N, 3 uint8) of every ``every``-th frame
    of a TUM sequence, back-projected with the ground-truth poses (the room the camera saw)."""
    frames = tum.read_frames(folder)
    if max_frames > 0:
        frames = frames[:max_frames]
    traj = tum.Trajectory.load(os.path.join(folder, 'groundtruth.txt'))
    pts, cols = [], []
    for f in frames[::max(1, every)]:
        pose = traj.pose_at(f.stamp)
        if pose is None:
            continue
        depth = tum.load_depth(f.depth_path, depth_scale)[::stride, ::stride]
        rgb = tum.load_rgb(f.rgb_path)[::stride, ::stride]
        k = intrinsics
        # Pixel u' of the subsampled image is pixel stride * u' of the full one.
        xyz = depth_to_xyz(depth, k['fx'] / stride, k['fy'] / stride, k['cx'] / stride, k['cy'] / stride)
        ok = np.isfinite(xyz[:, :, 2]) & (xyz[:, :, 2] < max_range)
        pts.append(apply(pose_to_matrix(*pose), xyz[ok]))
        cols.append(rgb[ok])
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    return np.concatenate(pts), np.concatenate(cols)


# Label positions tried around an object's centre (points): right above, right below, left
# above, left below, then further up and down; the first that overlaps no label drawn so far.
LABEL_OFFSETS = [(4, 4), (4, -14), (-4, 4), (-4, -14), (4, 18), (4, -28), (-4, 18), (-4, -28),
                 (4, 32), (4, -42)]


def _place_labels(fig, ax, labelled):
    """Annotate each (entry, colour) where its label overlaps no earlier one (else the first spot)."""
    renderer = fig.canvas.get_renderer()
    taken = []
    for e, color in labelled:
        text = '%s (%s)' % (e.label, e.extra.get('times_seen', ''))
        for k, (dx, dy) in enumerate(LABEL_OFFSETS):
            a = ax.annotate(text, (e.x, e.y), xytext=(dx, dy), textcoords='offset points', fontsize=8,
                            ha='left' if dx > 0 else 'right', color='black',
                            bbox=dict(boxstyle='round,pad=0.15', fc='white', ec=color, alpha=0.8))
            box = a.get_window_extent(renderer).expanded(1.05, 1.1)
            if not any(box.overlaps(t) for t in taken) or k == len(LABEL_OFFSETS) - 1:
                taken.append(box)
                break
            a.remove()


def plot_topdown(points, colors, entries, path, title='object map (top view)'):
    """The objects (boxes coloured by shape, labelled) over the floor-projected cloud."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle
    fig, ax = plt.subplots(figsize=(10, 9))
    if len(points):
        order = np.argsort(points[:, 2])            # higher points drawn last (table tops over the floor)
        ax.scatter(points[order, 0], points[order, 1], c=colors[order] / 255.0, s=1.0, marker='s',
                   linewidths=0, alpha=0.6)
    labelled = []
    for e in sort_entries(entries):
        color = SHAPE_COLORS.get(e.extra.get('shape'), (0.5, 0.5, 0.5))
        lx = e.lx if np.isfinite(e.lx) else 0.1
        ly = e.ly if np.isfinite(e.ly) else 0.1
        ax.add_patch(Rectangle((e.x - lx / 2, e.y - ly / 2), lx, ly, fill=False, lw=1.8, ec=color))
        ax.plot(e.x, e.y, '+', color=color, ms=8)
        labelled.append((e, color))
    if entries:       # zoom on the mapped objects
        xs, ys = [e.x for e in entries], [e.y for e in entries]
        pad = 0.4
    elif len(points):
        xs, ys = list(np.percentile(points[:, 0], [1, 99])), list(np.percentile(points[:, 1], [1, 99]))
        pad = 0.1
    else:
        xs = ys = []
    if xs:
        ax.set_xlim(min(xs) - pad, max(xs) + pad)
        ax.set_ylim(min(ys) - pad, max(ys) + pad)
    ax.set_aspect('equal')
    _place_labels(fig, ax, labelled)
    ax.set_xlabel('x in map [m]')
    ax.set_ylabel('y in map [m]')
    ax.grid(alpha=0.3)
    handles = [Rectangle((0, 0), 1, 1, fill=False, ec=c, lw=1.8, label=s) for s, c in SHAPE_COLORS.items()]
    ax.legend(handles=handles, loc='upper right', fontsize=8, title='shape')
    ax.set_title('%s: %d objects; label (times seen)' % (title, len(entries)))
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
