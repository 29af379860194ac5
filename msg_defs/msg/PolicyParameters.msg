# Linear-Gaussian policy a ~ N(theta^T phi(s), diag(sigma^2)), theta row-major.
std_msgs/Header header
string system
# role: who published it and what it is. source: the source learner's policy during its training
# (each iteration); source_optimal: the final pi*_S (latched; what the target learner waits for);
# target: the target learner's policy (tracking and improvement phases); baseline: the baseline's.
string role             # source | source_optimal | target | baseline
uint64 iteration
uint32 n_features       # dimension of phi(s)
uint32 k                # action dimension
float64[] theta         # n_features*k, row-major
float64[] sigma         # k exploration standard deviations
string feature_map      # name of the feature map phi
