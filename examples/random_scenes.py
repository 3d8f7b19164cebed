"""Build multi-solid scenes by hand, batch them, and train Unisoma for a few steps.

    python examples/random_scenes.py --steps 30

Copy this to start from your own arrays: replace `random_scene` with `make_scene`
fed from your solver's output (one [N_i, 3] array per object).
"""
import argparse

import torch
from torch_geometric.loader import DataLoader

from torch_unisoma import SceneSchema, Unisoma, random_scene, validate_scene
from torch_unisoma.transforms import ObjectKNNGraph

parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=30)
args = parser.parse_args()

schema = SceneSchema(
    deformable=["metal", "rubber"], rigid=["die1", "die2"], loads=["die1", "die2"],
    contacts=[("metal", "rubber"), ("metal", "die1"), ("metal", "die2"), ("rubber", "die1"), ("rubber", "die2")],
)
g = torch.Generator().manual_seed(0)
knn = ObjectKNNGraph(k=3)
scenes = []
for _ in range(12):
    sizes = torch.randint(80, 160, (2,), generator=g).tolist()        # every scene a different size
    data = knn(random_scene(schema, num_points=sizes, num_rigid_points=30, out_channels=3, generator=g))
    validate_scene(data, schema, require_edges=True)
    scenes.append(data)

model = Unisoma(schema, {"deformable": 3, "rigid": 3, "load": 6}, out_channels=3,
                hidden_channels=64, num_slices=16, heads=4)
optimizer = torch.optim.AdamW(model.parameters(), lr=5e-4, weight_decay=1e-5)
loader = DataLoader(scenes, batch_size=4, shuffle=True)
step = 0
while step < args.steps:
    for batch in loader:
        pred, y = model(batch), batch["deformable"].y
        loss = (pred - y).norm() / y.norm()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        step += 1
        if step % 10 == 0 or step == 1:
            print(f"step {step:3d}  relative L2 {loss.item():.4f}")
        if step >= args.steps:
            break
