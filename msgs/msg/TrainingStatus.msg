# Progress of the NeRF trainer in nerf_node.
std_msgs/Header header
# Training steps done so far.
uint64 iterations
# Loss of the latest step (Huber).
float32 loss
# PSNR of the latest training batch in dB.
float32 psnr
# Keyframes the model trains on now.
uint32 keyframes
# Ray samples processed per second.
float32 samples_per_second
# Backend in use, e.g. "cpu" or "gpu: <adapter name>".
string backend
