# The inter-state mapping chi_S learned by unsupervised manifold alignment (row-major float64).
# target_state ~= chi_s @ (source_state - source_offset) + target_offset (offsets taken as 0 when
# empty), and chi_s_pinv the reverse.
std_msgs/Header header
string source_domain
string target_domain
uint32 source_dim       # d_S: source state dimension
uint32 target_dim       # d_T: target state dimension
uint32 d                # dimension of the shared latent space
uint32 k                # number of nearest neighbours in the local geometry
float64 mu              # weight of the cross-domain similarity term
float64[] chi_s         # target_dim*source_dim, source -> target
float64[] chi_s_pinv    # source_dim*target_dim, target -> source
float64[] alpha_s       # source_dim*d
float64[] alpha_t       # target_dim*d
float64[] source_offset # source_dim, optional centring (may be empty)
float64[] target_offset # target_dim, optional centring (may be empty)
float64 procrustes      # Procrustes score of the alignment
string feature_map      # name of the feature map applied before alignment
uint32 n_source_points
uint32 n_target_points
# How the mapping was made (so a mapping read from a topic or a bag says it): the aligner's name
# (core.align: uma, dynamics, gw, anchored, or a reference such as oracle) and the mapping's whole
# metadata as one JSON object (aligner_params, scores, domains, ...; NaN allowed). When
# metadata_json is set, msg_to_mapping takes the metadata from it; the fields above stay filled
# for tools that read them.
string aligner
string metadata_json
