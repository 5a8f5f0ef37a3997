std_msgs/Header header
uint32 episode                    # the RobotState this action answers
uint64 step
float64[] action                  # one value per actuator, within the actuator control range
