"""rclpy plumbing every node of the suite shares: parameter declaration, spinning, the hot path."""
