std_msgs/Header header
uint32 version                    # increments with every publication
string architecture               # "gn" | "mlp"
string robot
uint8[] data                      # everything needed to rebuild the model: weights, normalisers, config
uint64 dataset_size               # transitions the weights were trained on
float64 train_loss
float64 validation_loss
