regularisation: .nan
period: -1
