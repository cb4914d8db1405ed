plugins: 5
